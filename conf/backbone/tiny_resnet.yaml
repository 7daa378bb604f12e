# Tiny test ResNet (4 stages, 96 channels out); timm `test_resnet`. For tests and demos only: random init by default.
name: tiny_resnet
family: cnn
pretrained: false
weights: null            # a local weight file; null = ${paths.weights_dir}/<name>.safetensors
weights_dir: ${paths.weights_dir}
freeze_blocks: 0         # freeze the first k blocks (ViT) / stages (CNN); 0 = train all
freeze_stem: false       # authors: patch/position embeddings and pre-LN stay trainable | true: frozen with the k blocks
frozen: false            # freeze the whole backbone
img_size: 224
mean: [0.5, 0.5, 0.5]   # input normalization (the data pipeline applies it)
std: [0.5, 0.5, 0.5]
