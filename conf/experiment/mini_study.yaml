# @package _global_
# A miniature of the whole study that runs on a laptop CPU in minutes (and in tests/test_study.py):
# two tiny randomly initialised backbones x two sizes x two splits x both tasks on data=sample.
#   python train.py -m experiment=mini_study hydra/launcher=submitit_local
# (submitit starts all 16 jobs at once, about 0.7 GB each; on a small machine run one task at a time,
# task=rigid then task=fmatrix, with OMP_NUM_THREADS=1)
#   python -m geo_transfer.results outputs/multiruns/mini_study --out outputs/mini_study_results
# The numbers mean nothing; the sweep exercises every step of the paper pipeline.
defaults:
  - rigid_grid
  - override /data: sample
  - override /backbone: tiny_resnet
  - override /trainer: cpu
  - override /logger: none
  - override /protocol: ours       # fast evaluation (one centre crop); the numbers mean nothing either way
  - _self_

budget:
  mode: steps              # trainer.max_steps below, not the grids' epoch tables
encoder:
  conv_channels: [16, 32]  # the paper's [256, 512] would dwarf the tiny backbones
task:
  head:
    hidden: [32, 32]
data:
  batch_size: 4
  num_workers: 0
  tile_stride: 128         # few, barely overlapping tiles
  test_pairs_per_image: 1
  scene:                   # task=fmatrix: small planar-scene pools
    train_scenes: 48
    val_scenes: 8
    test_scenes: 8
trainer:
  max_steps: 8
  val_check_interval: 4
  limit_val_batches: 2
  enable_progress_bar: false
  log_every_n_steps: 4
panel_pairs: 0

hydra:
  sweep:
    dir: ${paths.log_dir}/multiruns/mini_study
  sweeper:
    params:
      task: rigid,fmatrix
      backbone: ${backbones:tiny}   # the registry entries tagged tiny: tiny_vit, tiny_resnet
      data.n: 8,16
      data.split: 0,1
