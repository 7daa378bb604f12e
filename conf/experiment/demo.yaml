# @package _global_
# The main job on the embedded default (`make demo`): a miniature of the paper's question, does pretraining help
# few-shot geometric regression? The rigid task on scikit-image photos, trained twice with the same network, data,
# budget, seed and freezing: EfficientNet-Lite0 with its ImageNet weights (shipped in a package, no network) and
# the same network randomly initialised; both tested on two photos neither saw. When both runs are done,
# geo_transfer.demo.DemoTable prints one table: zero baseline, random init, pretrained, and their ratios.
# CPU, about 6 minutes on 2 idle cores. Every setting the comparison relies on is written here, so a change of
# the project's defaults does not change the demo.
defaults:
  - override /data: sample
  - override /task: rigid
  - override /backbone: efficientnet_lite0
  - override /trainer: cpu
  - override /logger: tensorboard
  - override /protocol: ours       # the demo's table was measured with these settings
  - _self_

seed: 0
finetune: full
backbone:
  freeze_blocks: 4         # stem + the first 4 of 7 stages fixed, the last 3 stages fine-tuned (as in the
  freeze_stem: true        # paper's freezing study); it also keeps the step cheap on a CPU
  img_size: 224            # paper
# Training a new head and the last stages in a few hundred steps needs these departures from the paper's settings:
optim:
  lr: 1.0e-3               # paper: 1e-4; 10x here for a budget 15x shorter than our default 3000 steps
  backbone_lr: null
  weight_decay: 0.0
task:
  max_angle_deg: 30        # paper
  max_shift_px: 32         # paper
  loss:
    alpha: 1.0             # equal weight for angle and shift: with the paper's 10 the angle lags far behind
    delta: 1.0
  monitor: val/shift_l2_px
encoder:
  inputs: both             # paper
  features: conv           # paper
  conv_channels: [256, 512]
  pool_kernel: 2
data:
  outside: black           # uncovered pixels stay black
  augment_on: worker       # the path the demo's table was measured with
  jitter:
    brightness: 0.2
    contrast: 0.2
    blur_prob: 0.5
    blur_sigma: [0.1, 1.5]
    blur_kernel: null      # sized from sigma
  n: null                  # all training tiles of the 14 training photos
  batch_size: 8            # 16 images a step (two per pair): the step is the cost on a CPU
  num_workers: 1
  val_pairs_per_image: 1
  test_pairs_per_image: 1  # 110 test pairs from the two test photos (coffee, chelsea)
trainer:
  max_steps: 200
  val_check_interval: 200  # one validation, at the end
  limit_val_batches: 4     # 32 val pairs: a sanity number, not used to choose a checkpoint
  enable_progress_bar: true
test:
  ckpt: last               # a fixed budget: both runs are tested after their last step
  baselines: true
  baseline_names: null     # the zero transform
  passes: 1                # centre crops
panel_pairs: 2

hydra:
  mode: MULTIRUN
  sweep:
    dir: ${paths.log_dir}/demo/${now:%Y-%m-%d}_${now:%H-%M-%S}
    subdir: pretrained=${backbone.pretrained}
  sweeper:
    params:
      backbone.pretrained: true,false
  callbacks:
    demo_table:
      _target_: geo_transfer.demo.DemoTable
