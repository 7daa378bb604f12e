# Data-parallel training on several GPUs (one process per GPU, gradients all-reduced).
#   python train.py trainer=ddp trainer.devices=4                           # one run, this machine
#   python train.py -m experiment=kitti_grid trainer=ddp trainer.devices=4 hydra/launcher=slurm
# data.batch_size is per process: the effective batch is devices x data.batch_size, so
# data.batch_size=2 with 4 GPUs keeps the paper's F batch of 8 (data.batch_size=8 gives 32, four times it).
# A local -m sweep cannot use the re-launching ddp strategy (each rank would re-run the sweep): use
# trainer.strategy=ddp_spawn there.
defaults:
  - default
accelerator: gpu
devices: 2
num_nodes: 1
strategy: ddp
precision: bf16-mixed
sync_batchnorm: true       # BatchNorm statistics over the whole batch, as on one GPU
