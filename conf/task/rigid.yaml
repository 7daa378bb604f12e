# @package _global_
# 2D rigid transform between an image and its rotated, shifted copy (3 parameters).
task:
  name: rigid
  max_angle_deg: 30          # angle ~ U[-30, 30] degrees (paper)
  max_shift_px: 32           # tx, ty ~ U[-32, 32] (paper, with no unit); pixels, the unit of its errors
  head:
    hidden: [512, 1024]      # MLP 512 -> 1024 (ReLU) -> 3 (paper)
    dropout: 0.0
  loss:
    alpha: 10.0              # L = MSE(theta) + Huber(theta) + alpha * (MSE(s) + Huber(s)); paper alpha = 10
    delta: 1.0               # Huber threshold in normalized units
  monitor: val/loss          # checkpoint selection (ours; the authors test the last model) | val/shift_l2_px
