# @package _global_
# CNN vs ViT at equal pretraining (docs/backbones.md): the two pairs whose CNN and ViT share their training data and
# objective -- DINOv3 on LVD-1689M (ConvNeXt-B, ViT-B/16) and CLIP on LAION-400M (ConvNeXt-B, ViT-B/16) -- on the F
# task with kitti_grid's protocol: the authors' data ratios x three splits, the authors' code's budget (protocol=authors).
# The paper's own comparison changes the pretraining with the architecture; here only the architecture changes.
#   python train.py -m experiment=controlled_grid                 # 4 x 9 x 3 = 108 jobs
#   python -m geo_transfer.run.sweeps plan experiment=controlled_grid
#   python -m geo_transfer.results <log_dir>/multiruns/controlled_grid --out results/controlled   # one panel per pair
defaults:
  - kitti_grid
  - override /backbone: dinov3_vitb16
  - _self_

hydra:
  sweep:
    dir: ${paths.log_dir}/multiruns/controlled_grid
  sweeper:
    params:
      backbone: ${backbones:controlled}   # the registry entries tagged controlled: both pairs
