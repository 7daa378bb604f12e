# @package _global_
# The F task of experiment=vit_vs_cnn_mini, on the planar two-view scenes (data=sample): experiment=f_sanity's
# setting (the pose head with its pose terms, the two maps fused by correlation, rotations up to 15 degrees, the
# fixed backbone's maps computed once), the one measured whose test pose beats "no rotation" and the constant F
# (docs/f_learning.md), at a shorter budget.
defaults:
  - override /task: fmatrix
  - override /f_head: pose
task:
  loss:
    rotation: 100.0        # f_sanity's weights
    translation: 1.0
optim:
  lr: 1.0e-4               # paper
encoder:
  inputs: correlation      # Rocco et al.'s correlation of the two maps (not the paper's: f_sanity)
model:
  cache_maps: true
data:
  batch_size: 16
  num_workers: 0           # stored maps: nothing for a worker to do
  n_splits: 2              # two disjoint training subsets of the scene pool
  scene:
    crop: center           # deterministic items, so their maps can be stored
    train_scenes: 512      # two disjoint subsets of 256 for the largest size
    val_scenes: 32
    test_scenes: 128       # standard error ~0.35 deg for the rotation
    max_rotation_deg: 15   # f_sanity's: the default 8 moves a view by under one cell of a 7 x 7 map
trainer:
  max_steps: 100           # the study's budget (its 48 jobs in 45 min on 2 cores)
  val_check_interval: 100
test:
  ckpt: last
