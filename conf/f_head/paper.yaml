# @package task
# The paper's F head and loss (the default): 8 outputs, third column = a c1 + b c2 (the authors' FunMatrix.py
# paramterization_layer, called in FMatrixRegressor.py @ 7e7c82a2 forward), built in pixels of the 224 x 224 input,
# then Frobenius-normalized; L = MSE + Huber on the unit-norm pixel F + 10 x SED (the paper; fixing the sign of F
# is ours, docs/protocol.md; the authors' params.py @ 0b6c12fb has SED_COEFF = [0.5]: task.loss.beta=0.5). Its
# epipoles start at the top-left pixel and cannot move far (docs/f_learning.md); f_head=orthonormal is the head
# that learns geometry.
head:
  parametrization: authors
  frame: pixel
loss:
  beta: 10.0
  frame: pixel
  sign: fixed
