# @package _global_
# Does the F model learn geometry? The smallest setting found whose TEST pose beats the constant F's and the
# uninformed "no rotation" (docs/f_learning.md, "f_sanity"), offline on the embedded planar scenes:
#   python train.py experiment=f_sanity
# EfficientNet-Lite0 with its ImageNet weights (shipped in a package), fixed; the two maps fused by correlation
# (encoder.inputs=correlation); the pose head (f_head=pose: F = A2^-T [t]x R A1^-1 from a rotation, a translation
# and two focal lengths) trained on the normalized F terms plus the pose terms (task.loss.rotation/translation);
# the backbone's maps computed once (model.cache_maps). None of these is the paper's: this is the check that the
# pipeline can learn F, not a paper setting.
# Expected (measured by tests/test_f_learning.py test_f_sanity..., on the 256 test scenes, the last checkpoint):
#   f_sanity     rot. 6.36 deg  transl. 50.4 deg  SED 405 px^2    AUC@10 0.004
#   constant F   rot. 10.20     transl. 56.1      SED 3,640       AUC@10 0.004
#   no rotation  rot. 7.69 (the test pairs' mean angle: what R_hat = I scores)
# i.e. rotation and translation are read from images never seen, clearly better than either uninformed guess, far from the
# eight-point algorithm on the GT points (2e-6 deg); with the float16 stored maps computed by ONNX Runtime and fused
# Adam (below): rot. 6.19, transl. 49.8, SED 422 (seed 0; docs/performance.md). 368-421 s on 2 cores, the maps
# 112-134 s of it; 234-238 s for another seed, which reads the stored maps (paths.cache_dir/maps) in 4 s (the tree
# before the maps were stored: 594-645 s, 11.7 GB peak RSS; now 2.6 GB). With the default 8-degree rotations nothing measured
# reads the rotation better than "no rotation" by more than its standard error (docs/f_learning.md).
defaults:
  - override /data: sample
  - override /task: fmatrix
  - override /f_head: pose
  - override /backbone: efficientnet_lite0
  - override /trainer: cpu
  - override /logger: tensorboard
  - override /protocol: ours       # deterministic centre-crop evaluation, one test pass
  - _self_

seed: 0
finetune: head_conv        # the backbone fixed; the encoder's two convolutions and the head train
backbone:
  pretrained: true
model:
  cache_maps: true         # the fixed backbone's maps of every pair once, stored (paths.cache_dir/maps: a second seed or loss weight reads them), then ~0.3 s a step on a CPU
  maps_engine: onnxruntime # Lite0's maps computed by ONNX Runtime: 3x its PyTorch forward on a CPU (docs/performance.md)
encoder:
  inputs: correlation      # Rocco et al.'s correlation of the two 7 x 7 maps, 49 channels (not the paper's)
optim:
  lr: 1.0e-4               # paper
  fused: true              # Adam's fused kernel on the CPU: 0.014 s a step against 0.111 for this 16 M-parameter head (docs/performance.md)
task:
  loss:
    rotation: 100.0        # ~ 100 x angle^2 (rad^2): a 4-degree error weighs ~0.5, as a 45-degree translation error
    translation: 1.0
budget:
  mode: steps
data:
  n: null                  # the whole pool
  n_splits: 1
  batch_size: 32
  num_workers: 0           # the items are stored maps: nothing for a worker to do
  scene:
    crop: center           # deterministic items, so their maps can be stored
    train_scenes: 4096
    val_scenes: 32
    test_scenes: 256       # a mean over 256 pairs: standard error ~0.25 deg for the rotation, ~1.3 for the translation
    max_rotation_deg: 15   # the default's 8 move a view by under one 32-px cell of the 7 x 7 map (docs/f_learning.md)
trainer:
  max_steps: 1000
  val_check_interval: 250
  enable_progress_bar: false
test:
  ckpt: last               # the model after max_steps (a 32-pair val set does not pick better)
panel_pairs: 0             # the panels draw images; the run trains on maps
