# Run directories: outputs/<task>/runs/<time> for single runs; for sweeps
# outputs/<task>/multiruns/<sweep>/<job>, where <sweep> is `sweep_name` or else the sweep's command-line
# overrides (geo_transfer.run.naming.sweep_dir_name) and <job> the job's own (run_name): the same command
# finds the same directories again, so completed jobs are skipped and interrupted ones resumed.
defaults:
  - override sweeper: counting   # a sweep with failed jobs exits non-zero, counting them

run:
  dir: ${paths.log_dir}/${task.name}/runs/${now:%Y-%m-%d}_${now:%H-%M-%S}
sweep:
  dir: ${paths.log_dir}/${task.name}/multiruns/${sweep_dir_name:${sweep_name},${hydra.overrides.task}}
  subdir: ${run_name:${hydra.overrides.task}}
job:
  chdir: false
callbacks:
  run_dir:                 # an unwritable run or sweep directory stops with one line naming it
    _target_: geo_transfer.run.cli.CheckRunDirectory
