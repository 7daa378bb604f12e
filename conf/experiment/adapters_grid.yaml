# @package _global_
# Low-rank adapters against freezing (docs/backbones.md): CLIP ViT-B/32 (the paper's freezing study) and DINOv3
# ViT-B/16, each with finetune=lora (adapters in every block of the frozen backbone) and with the freezing depths of
# freeze_grid (the first k of 12 blocks frozen, k in {0, 4, 8} and 12: the fully frozen network), on the F task
# with kitti_grid's protocol: the authors' data ratios x three splits.
#   python train.py -m experiment=adapters_grid                   # 2 x 5 x 9 x 3 = 270 jobs
#   python train.py -m experiment=adapters_grid lora.rank=16      # other adapter settings (conf/train.yaml: lora)
#   python -m geo_transfer.run.sweeps plan experiment=adapters_grid
# One axis, `adaptation` (conf/adaptation/), pairs each finetune mode with its backbone setting: LoRA with no block
# frozen (the adapters go into every block), full fine-tuning with k blocks frozen.
defaults:
  - kitti_grid
  - override /backbone: clip_vitb32
  - override /adaptation: lora
  - _self_

hydra:
  sweep:
    dir: ${paths.log_dir}/multiruns/adapters_grid
  sweeper:
    params:
      backbone: ${backbones:adapters}   # the registry entries tagged adapters: CLIP ViT-B/32, DINOv3 ViT-B/16
      adaptation: lora,freeze_0,freeze_4,freeze_8,freeze_12
