# SLURM through submitit: one SLURM job (array task) per sweep job.
#   python train.py -m experiment=kitti_grid hydra/launcher=slurm hydra.launcher.partition=gpu
#   python train.py -m experiment=mini_study hydra/launcher=slurm trainer=cpu    # a CPU partition: no GPU asked for
# Logs of each job: <sweep dir>/.submitit/<slurm job id>/; results: <sweep dir>/<run name>/ (docs/cluster.md).
# GPUs, CPUs and memory follow the trainer: GPU trainers (accelerator auto, gpu) ask for trainer.devices
# GPUs, 8 CPUs and 64 GB; trainer=cpu asks for no GPU, 2 CPUs and 4 GB. Set any of them explicitly.
# Completed jobs (metrics.json present) are not submitted at all.
defaults:
  - submitit_slurm         # the plugin's schema; the values below override its defaults

_target_: hydra_plugins.geo_transfer_launcher.skip_completed.SkipCompletedSlurmLauncher

partition: null            # the cluster's GPU partition (`sinfo -s` lists them); null = the cluster default
account: null              # billing account, where the cluster needs one
qos: null
constraint: null           # node features, e.g. a100
timeout_min: 720           # wall-clock limit of one job; a job that reaches it is requeued (max_num_timeout)
gpus_per_node: ${if_gpu:${trainer.accelerator},${trainer.devices},0}  # trainer=ddp trainer.devices=4 asks for 4 GPUs ...
tasks_per_node: ${trainer.devices}   # ... and starts one process per GPU: SLURM starts the DDP ranks
cpus_per_task: ${if_gpu:${trainer.accelerator},8,2}   # loader workers (data.num_workers) + the training process
mem_gb: ${if_gpu:${trainer.accelerator},64,4}         # host memory per node
nodes: 1
array_parallelism: 32      # jobs of the sweep that run at the same time
max_num_timeout: 3         # times a job that hit timeout_min or was preempted is requeued; it resumes from last.ckpt
signal_delay_s: 120        # seconds before the limit at which submitit is warned to requeue
setup: null                # shell lines run before the job, e.g. ["source .venv/bin/activate", "export HF_HUB_OFFLINE=1"]
additional_parameters: {}  # any other sbatch option, e.g. {mail-type: FAIL, mail-user: me@example.org}
