# @package _global_
# The paper's hyper-parameter search of the rigid task: Adam lr in {6e-5, 1e-4} x batch in {32, 4}, every
# backbone (the axis of paper_sweep: ${backbones:paper}), at one training size and split (the paper does not say
# at which; ours: the largest, 4048, split 0).
#   python train.py -m experiment=rigid_hparams                   # 2 x 2 x 7 = 28 jobs
#   python train.py -m experiment=rigid_hparams data.n=256        # at another size
# rigid_grid uses lr 1e-4 and batch 32 (conf/train.yaml, conf/data/imagenette.yaml): the paper does not say which
# pair it chose; 32 is the authors' loaders' batch (docs/protocol.md, rigid batch), 1e-4 ours (the F task's lr).
defaults:
  - rigid_grid
  - _self_

hydra:
  sweep:
    dir: ${paths.log_dir}/multiruns/rigid_hparams
  sweeper:
    params:
      optim.lr: 6e-5,1e-4
      data.batch_size: 32,4
      data.n: 4048
      data.split: 0
