# @package _global_
# Rigid-transform study: the seven pretrained backbones x training sizes x splits on Imagenette.
#   python train.py -m experiment=rigid_grid                      # all 7 x 4 x 2 = 56 jobs, one after another
#   python train.py -m experiment=rigid_grid hydra/launcher=slurm # on a cluster (docs/cluster.md)
# Any grid axis can be overridden: python train.py -m experiment=rigid_grid data.n=64,256 backbone=dino_vitb16
#
# This file is also the protocol the other studies share (kitti_grid, flyingthings_grid, freeze_grid,
# ablation, mini_study extend it): early stopping on the val loss, the best-val checkpoint tested,
# the training budget (epochs per data size; `python -m geo_transfer.sweeps plan experiment=rigid_grid` prints it), and fixed job directories, so that running a sweep again skips its completed
# jobs and resumes its interrupted ones (geo_transfer/runs.py).
defaults:
  - override /data: imagenette
  - override /task: rigid
  - override /callbacks: early_stopping

resume: true               # an interrupted job continues from <job dir>/checkpoints/last.ckpt
force: false               # true: discard a job's metrics.json and checkpoints and train it again

budget:
  mode: epochs             # epochs: the tables below (default) | steps: trainer.max_steps optimizer steps at every size
  epochs: 400              # rigid: the authors' 400 epochs at every size (AffineRegressor.py num_epochs), cut short
                           # by early stopping; a {size: epochs} table (kitti_grid) takes the largest size <= n
  val_every_n_epochs: 1    # validate (and checkpoint) at the end of every k-th epoch (authors: every epoch)
  patience_epochs: 40      # early stopping after this many epochs without a lower val loss (ours; the authors
                           # stop on the val loss too but their patience is not in the public code)

callbacks:
  early_stopping:
    monitor: val/loss      # the authors' stopping rule: the val loss (checkpoints follow task.monitor)

hydra:
  sweep:
    dir: ${paths.log_dir}/multiruns/rigid_grid
    subdir: ${run_name:${hydra.overrides.task}}   # e.g. backbone=dino_vitb16,data.n=64,data.split=0
  sweeper:
    params:
      backbone: resnet152,efficientnetv2_m,clip_rn101,clip_rn50x4,clip_vitb32,clip_vitb16,dino_vitb16
      data.n: 4048,1048,256,64   # the authors' code
      data.split: 0,1            # data.n_splits=2 disjoint subsets of the training pool
