# KITTI Odometry fundamental-matrix pairs (geo_transfer/data/kitti/kitti_datamodule.py).
# root holds sequences/NN/{image_0,image_1,calib.txt,times.txt} and poses/NN.txt (the official zips extract to dataset/).
defaults:
  - _input
  - _jitter@jitter
  - _correspondences@correspondences
  - _self_
_target_: geo_transfer.data.kitti.kitti_datamodule.KittiDataModule
root: ${paths.data_dir}/kitti_odometry
# Sequence lists as in the authors' code (the paper does not list them):
train_sequences: ["00", "02", "03", "05"]
val_sequences: ["06", "07", "08"]
test_sequences: ["09"]
frame_range: null          # [start, stop) of the frames used in every sequence; null = all (e.g. [0, 21] for a partial copy)
pairing: stereo            # stereo (paper): image_0 + image_1 of one frame | sequential: image_0 of frames i, i + frame_gap
frame_gap: 1               # pairing=sequential only; a list (e.g. [1, 2, 4]) pairs frame i with i + g for every g
min_baseline: 0.1          # metres; pairs whose camera moved less (car standing still) are skipped and counted
n: null                    # training pairs (null = the whole split)
ratio: null                # instead of n: the share of each training sequence its window takes (max(8, int(len * ratio))
                           # pairs per sequence, the authors' size axis); the protocol's val_window follows it
split: 0
n_splits: 3                # each training sequence is cut into 3 equal, disjoint parts (paper), one per split,
                           # each contiguous (ours, like the authors' head/mid/tail windows)
subset_mode: window        # authors: a contiguous window per sequence part (head/mid/tail), length proportional to
                           # the sequence (Dataset.py get_dataloader_stereo) | random: n pairs drawn from the part
subset_seed: 0             # subset_mode=random only
eval_seed: 1234
val_size: 500              # evaluation pairs, evenly spaced over the sequences (null = all)
test_size: null
crop: random               # crop of training items: random | center (evaluation is always centred)
augment_on: worker         # worker: each training pair cropped and jittered in a loader worker | device: batched on the training device (see docs/protocol.md)
batch_size: 8              # paper, F section; the authors' params.py: BATCH_SIZE = [8]
num_workers: 4
pin_memory: true
