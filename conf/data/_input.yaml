# The network input every data set makes: resize to image_size x image_size (non-uniform: aspect ratios change),
# crop crop_size x crop_size (paper), normalize with the backbone's mean/std. Shared by every data set (in its
# defaults: `- _input`).
image_size: 256
crop_size: 224
mean: ${backbone_spec:${backbone.name},mean}   # the backbone's input normalization, from the backbone registry
std: ${backbone_spec:${backbone.name},std}
cache_dir: ${paths.cache_dir}
