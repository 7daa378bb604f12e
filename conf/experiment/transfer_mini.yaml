# @package _global_
# The paper's question for the F task, in miniature, on one machine with no network: EfficientNet-Lite0 pretrained
# (ImageNet weights from its package) vs the same network randomly initialised, x a few training sizes, on the
# embedded planar two-view scenes (data=sample). Then the paper-style figure, error vs training size, one line
# per initialization (init_*.png):
#   python train.py -m experiment=transfer_mini                  # 2 inits x 3 sizes = 6 jobs, one after another
#   python -m geo_transfer.results outputs/multiruns/transfer_mini --out outputs/transfer_mini_results
# On the KITTI slice instead: data=kitti data.root=<...> (conf/data/kitti.yaml). The same budget, seed and
# freezing for both inits; every setting the comparison relies on is written here.
# What it shows: NOT that the F model learns geometry. At this budget neither init does: measured with the
# paper's head (the authors' rank-2 layer in pixels, loss with 10 x SED) at lr 1e-3, data.n=256, on the 32 test
# scenes, SED and pose side by side:
#   pretrained   SED 2,625  rot. 88.5 deg  transl. 55.4 deg  AUC@10 0.00
#   random init  SED 2,288  rot. 83.3 deg  transl. 55.4 deg  AUC@10 0.00
#   constant F   SED 14,517 rot.  5.9 deg  transl. 55.0 deg  AUC@10 0.02
# SED falls below the constant F's while the pose is worse than the constant's: that head keeps its epipoles at
# the top-left pixel. The lr is now the paper's 1e-4 (1e-3 stalls the F head) and the sweep has not been
# re-measured since; no other budget replaces its 150 steps, because none found fits a CPU: in the learning curve
# of docs/f_learning.md no F model (tiny_resnet end to end; Lite0 pretrained or random with its backbone fixed,
# f_head=orthonormal, 256 or 2048 scenes, up to 500 steps) beats the constant F's test pose on these scenes. The
# one that comes closest fuses the maps by correlation (encoder.inputs=correlation, frozen Lite0, on stored maps):
# translation 34.2 deg against the constant's 55.7 (8192 scenes, 5000 steps), rotation never below the constant's
# (6.1-12.6 deg against 4.4-5.3).
# Read its SED as "fits the pairs' points", never as "recovers the pose"; f_head=orthonormal is the head that can
# learn geometry (the overfit check, docs/f_learning.md). The one setting measured whose test pose beats the
# constant F's is experiment=f_sanity (the pose head with pose terms, rotations up to 15 deg, stored maps).
defaults:
  - rigid_grid             # the shared sweep protocol: fixed job directories, resume, budget
  - override /data: sample
  - override /task: fmatrix
  - override /backbone: efficientnet_lite0
  - override /trainer: cpu
  - override /logger: none
  - override /callbacks: default   # a fixed step budget, no early stopping
  - override /protocol: ours       # a miniature on the embedded data: our settings, fixed
  - _self_

seed: 0
finetune: full
backbone:
  freeze_blocks: 4         # stem + 4 of 7 stages fixed for both inits (as in the demo)
optim:
  lr: 1.0e-4               # paper; 1e-3 makes the F head's 13,824-input first layer jump (docs/f_learning.md)
task:
  monitor: val/sed
budget:
  mode: steps
data:
  split: 0
  n_splits: 1              # one split: the largest size uses the whole training pool
  batch_size: 8
  num_workers: 1
  scene:                   # planar-scene pools: the largest size below uses the whole training pool
    train_scenes: 256
    val_scenes: 16
    test_scenes: 32
trainer:
  max_steps: 150
  val_check_interval: 50
  enable_progress_bar: false
test:
  ckpt: best               # best val SED (ours; the paper does not say which checkpoint it tests)
panel_pairs: 0

hydra:
  sweep:
    dir: ${paths.log_dir}/multiruns/transfer_mini
    subdir: ${run_name:${hydra.overrides.task}}
  sweeper:
    params:
      backbone: efficientnet_lite0
      backbone.pretrained: true,false
      data.n: 16,64,256
      data.split: 0
