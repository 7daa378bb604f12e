# Hydra's basic sweeper that runs every job and ends a sweep with failed jobs with one error line counting them
# and a non-zero exit status (hydra_plugins/geo_transfer_launcher/sweeper.py). Selected in conf/hydra/default.yaml.
_target_: hydra_plugins.geo_transfer_launcher.sweeper.CountingSweeper
max_batch_size: null
params: null
