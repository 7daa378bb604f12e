# Fusion of the two feature maps and the features the head reads (paper defaults).
inputs: both               # both | transformed | both_hadamard | hadamard | correlation (not in the paper: Rocco et al. 2017, docs/f_learning.md)
features: conv             # conv | spatial | gap | cls (cls: ViTs only)
conv_channels: [256, 512]  # two 3x3 convs, each then BN and ReLU (paper: both, no order given; this order is ours)
pool_kernel: 2             # location-aware max-pool window (stride = window; null = global). The authors'
                           # code pools 2x2 but normalizes the argmax positions by the pooled size; we
                           # normalize them to [0, 1] over the input map.
