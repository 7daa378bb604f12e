# @package task
# Beyond the paper (named, never the default): F from a relative pose and two focal lengths, F_n = A2^-T [t]x R A1^-1
# in Hartley coordinates, A_i = diag(f_i, f_i, 1) about the image centre (geometry/fundamental.py pose_fundamental).
# 11 outputs: R in the 6D representation (starts at R = I), t, log f_i / focal. The rotation is an output of its own,
# so what the translation's learning does to F cannot turn it. Loss as f_head=orthonormal (docs/f_learning.md).
head:
  parametrization: pose
  frame: normalized
  focal: 2.0            # the focal length both views start from, in half-sides (2.0: 224 px on the 224 input)
loss:
  beta: 0.0
  frame: normalized
  sign: align
  rotation: 0.0         # + rotation * |R_hat - R|_F^2 / 2 (~ angle^2, rad^2): the head's rotation against the pair's
  translation: 0.0      # + translation * (1 - |cos|) of the angle between t_hat and t (direction, either sign)
