# @package _global_
# protocol=authors: the paper's runs as closely as the authors' public code allows (alonkaya/Thesis). Every value,
# with the file @ commit it comes from and where that code is ambiguous, is a row of docs/protocol.md (a test keeps
# the two equal). The default (conf/train.yaml); the paper's grids (conf/experiment/*_grid.yaml, ablation, cross_domain)
# select it by name.
protocol: authors
seed: 42                       # the first of the authors' seeds (params.py SEED = [42, 300, 500])
retry:
  not_learning: true           # a run that met the not-learning criterion is trained again with the next seed
  seeds: [42, 300, 500]
data:
  grayscale: true              # get_transform: Grayscale(num_output_channels=3) first, every image
  eval_crop: random            # val/test items cropped at random like training ones (RANDOM_CROP)
  eval_jitter: true            # val/test items jittered like training ones (one transform for every stage)
  val_window: true             # F: the val set is the training ratio's window of each val sequence
  jitter_views: shared         # rigid: one jitter of the crop, then the warp (the authors' CustomDataset)
  eval_redraw: all             # each test pass draws crop, jitter and rigid angle/shift again
test:
  ckpt: last                   # the model at the end of training (train_model: save_model, then test)
  passes: 10                   # FMatrixRegressor.test: 10 passes of random crops, averaged
budget:
  stopping: authors            # train_model's rule (geo_transfer/run/stopping.py)
  tables:                      # per study; a grid names its study (budget.study)
    rigid:
      size_axis: n
      epochs: {64: 1400, 256: 1000, 1048: 800, 4048: 400}   # the rigid-era Main.py
      val_every_n_epochs: 1
      min_share: 0.75          # AffineRegressor.train_model: epoch > int(num_epochs * 3/4)
      max_factor: 2            # for epoch in range(start, num_epochs * 2)
      not_learning: null       # the rigid loop has no such check
    kitti:
      size_axis: ratio         # data.ratio: max(8, int(len(sequence) * ratio)) pairs per sequence
      epochs: {0.3: 2000, 0.2: 4500, 0.1: 7000, 0.05: 14000, 0.0375: 18000, 0.025: 24000, 0.015: 40000,
               0.008: 65000, 0.004: 100000,                  # Main.py @ 0b6c12fb
               0.002: 150000}       # ours: no Main.py stored has 0.002; the steps of 0.004 (docs/protocol.md)
      val_every_n_epochs: 1
      min_share: 0.75          # FMatrixRegressor.train_model: 3/4 ...
      min_share_by_backbone: {resnet152: 0.6}                # ... and 3/5 for ResNet
      max_factor: 2
      not_learning: {metric: val/re1, at_share: 0.4, window: 100, threshold: 200.0}
    flyingthings:
      size_axis: n             # the authors' 170 / 80 / 9 scenes of 10 frames: 1700 / 800 / 90 pairs
      epochs: {90: 45000, 800: 18000, 1700: 8000}            # Main.py @ 0b6c12fb (9 -> 45000 as the run logs)
      val_every_n_epochs: 1
      min_share: 0.75
      min_share_by_backbone: {resnet152: 0.6}
      max_factor: 2
      not_learning: {metric: val/re1, at_share: 0.4, window: 100, threshold: 200.0}
