# @package _global_
# Fundamental matrix between two views (8 parameters -> rank-2 layer -> Frobenius-normalized F).
defaults:
  - override /data: kitti  # the paper's benchmark; data=flyingthings or data=sample on the command line win
task:
  name: fmatrix
  head:
    hidden: [1024, 512]      # MLP 1024 -> 512 (ReLU) -> 8 (paper)
    dropout: 0.0
  loss:
    alpha: 1.0               # L = MSE + alpha * Huber + beta * SED; paper alpha = 1
    beta: 10.0               # paper: 10; the authors' public code uses 0.5
    delta: 1.0
  pose_metrics: true         # also rot_err_deg, t_err_deg, pose_auc@5/10/20 from E = K2^T F K1 (beyond the paper)
  monitor: val/sed
