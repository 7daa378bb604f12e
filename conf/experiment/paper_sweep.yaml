# @package _global_
# What the paper's grids share (rigid_grid, kitti_grid, flyingthings_grid and the studies built on them); not a grid
# itself: protocol=authors (conf/protocol/authors.yaml: the authors' epochs per size, stopping rule, test of the final
# model; protocol=ours on the command line gives ours), the training budget of the grid's study
# (`python -m geo_transfer.run.sweeps plan experiment=<grid> [--compare-protocols]` prints it), the seven backbones, and
# fixed job directories, so that running a sweep again skips its completed jobs and resumes its interrupted ones
# (geo_transfer/run/naming.py).
defaults:
  - override /callbacks: early_stopping   # used by protocol=ours (budget.stopping=early_stopping)
  - override /protocol: authors

resume: true               # an interrupted job continues from <job dir>/checkpoints/last.ckpt
force: false               # true: discard a job's metrics.json and checkpoints and train it again

budget:
  mode: epochs             # epochs: the protocol's table of the study (default) | steps: trainer.max_steps at every size
  study: null              # each grid names its study: budget.tables.<study> of conf/protocol/<protocol>.yaml
  epochs: null             # a number or {size: epochs} here replaces the study's table (e.g. budget.epochs=2)
  val_every_n_epochs: null # likewise for the study's validation interval and (ours) patience
  patience_epochs: null

callbacks:
  early_stopping:
    monitor: val/loss      # ours: early stopping on the val loss (checkpoints follow task.monitor)

hydra:
  sweep:
    subdir: ${run_name:${hydra.overrides.task}}   # e.g. backbone=dino_vitb16,data.n=64,data.split=0
  sweeper:
    params:
      backbone: ${backbones:paper}   # the registry entries tagged paper: the seven of the paper, in its order
