# Sweeps through submitit on this machine: the code path of hydra/launcher=slurm without a cluster,
# to try a sweep before submitting it. Every job of the sweep starts at once as its own process;
# its stdout/stderr go to <sweep dir>/.submitit/<job id>/.
#   python train.py -m experiment=mini_study hydra/launcher=submitit_local
_target_: hydra_plugins.geo_transfer_launcher.skip_completed.SkipCompletedLocalLauncher  # completed jobs are not started
submitit_folder: ${hydra.sweep.dir}/.submitit/%j
timeout_min: 120           # a job still running after this is killed (it resumes when the sweep is re-run)
cpus_per_task: null
gpus_per_node: 0           # GPUs each job sees (CUDA_VISIBLE_DEVICES); 1 on a GPU workstation: all jobs share GPU 0
tasks_per_node: 1
mem_gb: null
nodes: 1
name: ${hydra.job.name}
stderr_to_stdout: false
