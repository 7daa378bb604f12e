# EfficientNetV2-M (Tan & Le, 2021), supervised on ImageNet-1k; timm `tf_efficientnetv2_m.in1k`, run at 224 (native 384). 54.1M parameters.
name: efficientnetv2_m
family: cnn
pretrained: true
weights: null            # a local weight file; null = ${paths.weights_dir}/<name>.safetensors
weights_dir: ${paths.weights_dir}
freeze_blocks: 0         # freeze the first k blocks (ViT) / stages (CNN); 0 = train all
freeze_stem: false       # authors: patch/position embeddings and pre-LN stay trainable | true: frozen with the k blocks
frozen: false            # freeze the whole backbone
img_size: 224
mean: [0.5, 0.5, 0.5]   # input normalization (the data pipeline applies it)
std: [0.5, 0.5, 0.5]
