# @package _global_
# protocol=ours: our deliberate departures from the authors' code where the paper is silent (docs/protocol.md
# says why for each). What the paper states is the same in both protocols. The demo, transfer_mini and mini_study
# select this file; a plain `python train.py` run and the paper's grids use conf/protocol/authors.yaml.
protocol: ours
retry:
  not_learning: false          # every seed's result counts as it is
  seeds: [42, 300, 500]
data:
  grayscale: false             # each backbone sees the colour it was pretrained on
  eval_crop: center            # deterministic evaluation: every model and baseline sees the same test pixels
  eval_jitter: false
  val_window: false            # one val set (data.val_size pairs) for every training size
  jitter_views: independent    # rigid: each view its own jitter draw
  eval_redraw: crop            # a test pass draws a new crop only (each item keeps its transform and jitter)
test:
  ckpt: best                   # the lowest task.monitor on the val set
  passes: 1                    # one centre crop
budget:
  stopping: early_stopping     # callbacks.early_stopping on val/loss with the patience below
  tables:
    rigid:
      size_axis: n
      epochs: 400              # at every size, cut short by early stopping
      val_every_n_epochs: 1
      patience_epochs: 40
      not_learning: null
    kitti:
      size_axis: n             # the pairs data.ratio gives; the grid's axis is data.ratio in both protocols
      epochs: {32: 1000, 64: 600, 128: 400, 256: 250, 512: 150, 1024: 100, 2048: 60}
      val_every_n_epochs: {32: 10, 128: 5, 512: 2, 1024: 1}
      patience_epochs: {32: 200, 128: 100, 512: 40, 1024: 20}
      not_learning: {metric: val/re1, at_share: 0.4, window: 100, threshold: 200.0}   # recorded, not acted on
    flyingthings:
      size_axis: n
      epochs: {32: 1000, 64: 600, 128: 400, 256: 250, 512: 150, 1024: 100, 2048: 60}
      val_every_n_epochs: {32: 10, 128: 5, 512: 2, 1024: 1}
      patience_epochs: {32: 200, 128: 100, 512: 40, 1024: 20}
      not_learning: {metric: val/re1, at_share: 0.4, window: 100, threshold: 200.0}
