# KITTI Odometry fundamental-matrix pairs (geo_transfer/data/kitti_datamodule.py).
# root holds sequences/NN/{image_0,image_1,calib.txt,times.txt} and poses/NN.txt (the official zips extract to dataset/).
_target_: geo_transfer.data.kitti_datamodule.KittiDataModule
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
split: 0
n_splits: 3                # each training sequence is cut into 3 equal contiguous parts, one per split (paper)
subset_seed: 0
eval_seed: 1234
val_size: 500              # evaluation pairs, evenly spaced over the sequences (null = all)
test_size: null
crop: random               # crop of training items: random | center (evaluation is always centred)
correspondences:
  cache: true              # false: SIFT on every item (slow; only to measure the loader)
  ratio: 0.8               # Lowe's ratio test
  n_features: 0            # SIFT keypoints per image (0 = all)
  sed_threshold: 0.01      # paper: 0.01; squared SED in px^2 of the 256x256 resized images (= the 224 crops' scale)
  max_points: 512          # matches kept per pair (the most distinctive)
  min_points: 8            # pairs with fewer matches are skipped at setup and counted
  threads: null            # SIFT threads while building the cache (null = all cores, at most 8)
batch_size: 32
num_workers: 4
pin_memory: true
image_size: 256            # resize to 256x256 (non-uniform), then crop 224x224 (paper)
crop_size: 224
mean: ${backbone.mean}
std: ${backbone.std}
cache_dir: ${paths.cache_dir}
