# FlyingThings3D fundamental-matrix pairs (geo_transfer/data/flyingthings/flyingthings_datamodule.py).
# root holds frames_<pass>/{TRAIN,TEST}/{A,B,C}/NNNN/{left,right}/NNNN.png and camera_data/{TRAIN,TEST}/.../camera_data.txt.
defaults:
  - _input
  - _jitter@jitter
  - _correspondences@correspondences
  - _self_
_target_: geo_transfer.data.flyingthings.flyingthings_datamodule.FlyingThingsDataModule
root: ${paths.data_dir}/flyingthings3d
render_pass: cleanpass     # cleanpass | finalpass
letters: [A, B, C]
# Splits: TEST scenes are the test set; val_scenes TRAIN scenes (evenly spaced, or a list like ["A/0032"]) are
# held out for validation, whole scenes, so validation shares no objects or camera path with training.
val_scenes: 100
pairing: stereo            # stereo: left + right of one frame (R = I, t = (-1, 0, 0)) | sequential: left at i, i + frame_gap
frame_gap: 1               # pairing=sequential only; a list (e.g. [1, 2, 4]) pairs frame i with i + g for every g
min_baseline: 0.01         # Blender units; sequential pairs whose camera moved less are skipped and counted
# Intrinsics (not in the dataset files): 1050 px for FlyingThings3D, Monkaa and Driving 35 mm; 450 for Driving 15 mm.
focal_px: 1050.0
principal_point: [479.5, 269.5]
intrinsics_size: [960, 540]
stereo_baseline: 1.0       # Blender units
n: null
ratio: null                # instead of n: the share of each training sequence its window takes (max(8, int(len * ratio))
                           # pairs per sequence, the authors' size axis); the protocol's val_window follows it
split: 0
n_splits: 3                # the training scenes are partitioned at random into 3 disjoint parts, whole scenes
subset_mode: window        # authors: a contiguous window per sequence part (head/mid/tail), length proportional to
                           # the sequence (Dataset.py get_dataloader_stereo) | random: n pairs drawn from the part
subset_seed: 0             # subset_mode=random only
eval_seed: 1234
val_size: 500
test_size: null
crop: random
augment_on: worker         # worker: each training pair cropped and jittered in a loader worker | device: batched on the training device (see docs/protocol.md)
batch_size: 8              # paper, F section; the authors' params.py: BATCH_SIZE = [8]
num_workers: 4
pin_memory: true
