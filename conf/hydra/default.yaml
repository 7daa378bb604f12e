# Run directories: outputs/<task>/runs/<time> for single runs, outputs/<task>/multiruns/<time>/<job> for sweeps.
run:
  dir: ${paths.log_dir}/${task.name}/runs/${now:%Y-%m-%d}_${now:%H-%M-%S}
sweep:
  dir: ${paths.log_dir}/${task.name}/multiruns/${now:%Y-%m-%d}_${now:%H-%M-%S}
  subdir: ${hydra.job.num}
job:
  chdir: false
callbacks:
  run_dir:                 # an unwritable run or sweep directory stops with one line naming it
    _target_: geo_transfer.cli.CheckRunDirectory
