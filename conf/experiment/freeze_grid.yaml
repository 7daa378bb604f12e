# @package _global_
# How much of CLIP ViT-B/32 to fine-tune, as the paper's figure: the F task on KITTI with the first k of its
# 12 transformer blocks frozen, k in {0, 4, 8} (the authors' params.py FROZEN_LAYERS), x sizes x splits. By default
# (backbone.freeze_stem=false, the authors') the patch / position embeddings and the pre-LN stay trainable.
#   python train.py -m experiment=freeze_grid                     # 3 x 7 x 3 = 63 jobs
#   python train.py -m experiment=freeze_grid backbone.freeze_stem=true            # our variant: stem frozen too
# The rigid variant (Imagenette, rigid_grid's sizes and splits):
#   python train.py -m experiment=freeze_grid task=rigid data=imagenette data.n=4048,1048,256,64 data.split=0,1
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
      backbone.freeze_blocks: 0,4,8
