# Entry config of evaluate.py: the model comes from the checkpoint's stored config; groups given on
# the command line (data=..., data.n=...) replace the checkpoint's data, e.g. for cross-domain tests.
defaults:
  - train
  - _self_

ckpt_path: null            # a checkpoint written by train.py
baseline: null             # or a baseline instead of a checkpoint: zero (rigid) | constant | gt | sift_ransac | sift_magsac | orb_ransac (each also _full) | eight_point (fmatrix)

hydra:
  run:
    dir: ${paths.log_dir}/${task.name}/eval/${now:%Y-%m-%d}_${now:%H-%M-%S}
