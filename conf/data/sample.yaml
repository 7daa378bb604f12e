# The embedded default: photos that ship with scikit-image, no download (see geo_transfer/data/sample/sample_datamodule.py).
# task=rigid: overlapping 256x256 tiles of each photo; task=fmatrix: planar two-view scenes textured with them.
# The data module follows task.name: SampleData.rigid = SampleDataModule, SampleData.fmatrix = PlanarDataModule
# (oc.select: read alone, without a task, this file names the rigid one).
defaults:
  - _input
  - _jitter@jitter
  - _self_
_target_: geo_transfer.data.sample.sample_datamodule.SampleData.${oc.select:task.name,rigid}
train_photos: [astronaut, camera, rocket, moon, brick, grass, gravel, hubble_deep_field, immunohistochemistry, retina, cell, motorcycle_left, page, text]
val_photos: [clock, coins]
test_photos: [coffee, chelsea]   # test pairs come from photos never used for training
photo_size: 384         # shorter side of a photo before tiling
tile_stride: 32
n: null                 # training pairs (null = all of the split)
split: 0
n_splits: 2
subset_seed: 0
eval_seed: 1234
val_pairs_per_image: 1
test_pairs_per_image: 2
max_angle_deg: ${oc.select:task.max_angle_deg,30}
max_shift_px: ${oc.select:task.max_shift_px,32}
outside: black            # authors (TF.affine on the 224 crop: uncovered corners black) | source: the rest of the 256x256 image
augment_on: worker       # worker: each pair rendered in a loader worker | device: batched on the training device (both tasks; see docs/protocol.md)
scene: {}               # task=fmatrix: overrides of the planar-scene defaults (geo_transfer/data/planar/planar_scenes.py PlanarSceneConfig), e.g. +data.scene.train_scenes=100
batch_size: 32
num_workers: 2
pin_memory: null        # null: pinned when a GPU is present
