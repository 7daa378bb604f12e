# @package _global_
# Fundamental-matrix study on KITTI *sequential* pairs (beyond the paper): image_0 at frames i and i + g for every
# g of data.frame_gap, so motion and F vary from pair to pair (on stereo pairs every normalized F is the same and
# the constant predictor reaches the GT floor). kitti_grid's grid and protocol; every run reports SED/AD and the
# relative-pose errors and AUCs (task.pose_metrics) beside the baselines below.
#   python train.py -m experiment=kitti_sequential_grid           # 7 x 9 x 3 = 189 jobs
#   python -m geo_transfer.results outputs/multiruns/kitti_sequential_grid --out results/kitti_sequential
defaults:
  - kitti_grid
  - _self_

data:
  pairing: sequential
  frame_gap: [1, 2, 4]     # our choice: 0.1 s to 0.4 s apart at 10 Hz; pairs under data.min_baseline are skipped
test:
  # constant F, the GT floor, the eight-point bound on the same points, and the classical estimators
  baseline_names: [constant, gt, eight_point, sift_ransac, sift_magsac]

hydra:
  sweep:
    dir: ${paths.log_dir}/multiruns/kitti_sequential_grid
