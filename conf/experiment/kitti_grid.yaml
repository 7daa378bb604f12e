# @package _global_
# Fundamental-matrix study on KITTI stereo pairs: the seven backbones x sizes 2166 .. 32 x three splits.
#   python train.py -m experiment=kitti_grid                      # 7 x 7 x 3 = 147 jobs
#   python train.py -m experiment=kitti_grid hydra/launcher=slurm hydra.launcher.partition=gpu
#   python -m geo_transfer.sweeps plan experiment=kitti_grid       # pairs, epochs and optimizer steps of every job
# The protocol (early stopping on the val loss, skip/resume, job directories) is rigid_grid's; the F task trains
# at the authors' batch 8 and lr 1e-4 (conf/data/kitti.yaml, conf/train.yaml) for the epochs below.
defaults:
  - rigid_grid
  - override /task: fmatrix
  - override /data: kitti
  - _self_

budget:
  epochs:                  # F: training pairs -> epochs (largest listed size <= n). Ours: the paper trains a number of
    32: 1000               # epochs per size without listing them (the authors' params.py: NUM_EPOCHS = 1500 for
    64: 600                # every size); about 4,000 to 16,000 optimizer steps at batch 8, cut short by early stopping.
    128: 400
    256: 250
    512: 150
    1024: 100
    2048: 60
  val_every_n_epochs:      # validate every k epochs: 500 val pairs cost more than a 4-step epoch at n = 32
    32: 10
    128: 5
    512: 2
    1024: 1
  patience_epochs:         # early stopping patience in epochs (ours)
    32: 200
    128: 100
    512: 40
    1024: 20

hydra:
  sweep:
    dir: ${paths.log_dir}/multiruns/kitti_grid
  sweeper:
    params:
      data.n: 2166,1024,512,256,128,64,32
      data.split: 0,1,2          # data.n_splits=3: each training sequence cut into 3 contiguous parts
