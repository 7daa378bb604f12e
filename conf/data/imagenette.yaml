# Imagenette rigid pairs (imagenette2 layout under root: train/<wnid>/*.JPEG, val/<wnid>/*.JPEG).
defaults:
  - _input
  - _jitter@jitter
  - _self_
_target_: geo_transfer.data.imagenette.imagenette_datamodule.ImagenetteDataModule
root: ${paths.data_dir}/imagenette2
download: false            # true: fetch imagenette2 with torchvision's downloader (needs the internet)
val_size: 500              # images of the val folder used for validation; the rest are the test set
n: null                    # training pairs (the authors' grid: 4048, 1048, 256, 64)
split: 0
n_splits: 2
subset_seed: 0
eval_seed: 1234
val_pairs_per_image: 1
test_pairs_per_image: 1
max_angle_deg: ${oc.select:task.max_angle_deg,30}
max_shift_px: ${oc.select:task.max_shift_px,32}
outside: black            # authors (TF.affine on the 224 crop: uncovered corners black) | source: the rest of the 256x256 image
augment_on: worker       # worker: each pair rendered in a loader worker | device: batched on the training device (rigid task; see docs/protocol.md)
batch_size: 32
num_workers: 4
pin_memory: true
