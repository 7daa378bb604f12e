# @package _global_
# The rigid task of experiment=vit_vs_cnn_mini, on the scikit-image photos (data=sample): the demo's task settings
# with the backbone fixed, on n fixed training pairs (data.fixed_train_pairs: one seeded crop and transform each,
# the same at every epoch; by default a training pair draws a new one each epoch), so that the fixed backbone's
# maps are computed once (model.cache_maps), as in the F arm.
defaults:
  - override /task: rigid
task:
  max_angle_deg: 30        # paper
  max_shift_px: 32         # paper
  loss:
    alpha: 1.0             # equal weight for angle and shift (as the demo: with the paper's 10 the angle lags)
    delta: 1.0
  monitor: val/shift_l2_px
optim:
  lr: 1.0e-4               # in the paper's grid (6e-5, 1e-4); the demo's 1e-3 left both fixed backbones' heads above
                           # the zero transform or near it (n=256, 100 steps: ViT 24.5 px, Lite0 16.5; at 1e-4 7.1, 13.0)
encoder:
  inputs: both             # paper
  features: conv           # paper
data:
  outside: black
  jitter: null             # no photometric jitter: the study compares features, and stored maps need none
  fixed_train_pairs: true
  batch_size: 8
  num_workers: 0           # stored maps: nothing for a worker to do
  n_splits: 2              # two disjoint training subsets of the photos' tiles
  val_pairs_per_image: 1
  test_pairs_per_image: 1  # 110 test pairs from the two test photos (coffee, chelsea)
trainer:
  max_steps: 100           # the study's budget (its 48 jobs in 45 min on 2 cores)
  val_check_interval: 100  # one validation, at the end
  limit_val_batches: 4
test:
  ckpt: last
model:
  cache_maps: true
