# @package _global_
# How much of CLIP ViT-B/32 to fine-tune, as the paper's figure ("incrementally frozen ... down to a fully frozen
# network"): the F task on KITTI with the first k of its 12 transformer blocks frozen, k in {0, 4, 8} (the authors'
# FROZEN_LAYERS) and k = 12, the fully frozen network (with every block frozen the stem is frozen too), x ratios x
# splits. For k < 12 (backbone.freeze_stem=false, the authors') the patch / position embeddings and the pre-LN train.
#   python train.py -m experiment=freeze_grid                     # 4 x 9 x 3 = 108 jobs
#   python train.py -m experiment=freeze_grid backbone.freeze_stem=true            # our variant: stem frozen too
# The rigid variant (Imagenette, rigid_grid's sizes and splits):
#   python train.py -m experiment=rigid_grid backbone=clip_vitb32 backbone.freeze_blocks=0,4,8,12
defaults:
  - kitti_grid
  - override /backbone: clip_vitb32
  - _self_

hydra:
  sweep:
    dir: ${paths.log_dir}/multiruns/freeze_grid
  sweeper:
    params:
      backbone: clip_vitb32
      backbone.freeze_blocks: 0,4,8,12
