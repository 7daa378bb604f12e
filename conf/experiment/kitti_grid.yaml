# @package _global_
# Fundamental-matrix study on KITTI stereo pairs: the seven backbones x the authors' data ratios x three splits.
#   python train.py -m experiment=kitti_grid                      # 7 x 9 x 3 = 189 jobs
#   python train.py -m experiment=kitti_grid hydra/launcher=slurm hydra.launcher.partition=gpu
#   python -m geo_transfer.run.sweeps plan experiment=kitti_grid --compare-protocols   # pairs, epochs, steps of every job
# The size axis is the authors' (params.py SEQ_RATIOS): data.ratio takes max(8, int(len(sequence) * ratio)) pairs of
# each training sequence, at its head / middle / tail for splits 0 / 1 / 2 (Dataset.py get_dataloader_stereo). The
# budget is the protocol's kitti table (conf/protocol/authors.yaml: epochs per ratio; ours: per training size).
defaults:
  - paper_sweep
  - override /task: fmatrix
  - override /data: kitti
  - _self_

budget:
  study: kitti

data:
  n: null                  # the size comes from data.ratio
  ratio: 0.2               # a single run's ratio; the sweep's axis is hydra.sweeper.params below

hydra:
  sweep:
    dir: ${paths.log_dir}/multiruns/kitti_grid
  sweeper:
    params:
      # params.py @ 0b6c12fb SEQ_RATIOS (the authors' 2166 ... 47 pairs) and 0.002, the paper's 32 pairs (SEQ_RATIOS of
      # params.py @ 6a766cfb; its epochs are ours: docs/protocol.md, where the authors' code is ambiguous)
      data.ratio: 0.2,0.1,0.05,0.0375,0.025,0.015,0.008,0.004,0.002
      data.split: 0,1,2          # data.n_splits=3: head / middle / tail window of every training sequence
