# ResNet-152 (He et al., 2016), supervised on ImageNet-1k; timm `resnet152.tv_in1k` (torchvision weights). 60M parameters.
name: resnet152
family: cnn
pretrained: true
weights: null            # a local weight file; null = ${paths.weights_dir}/<name>.safetensors
weights_dir: ${paths.weights_dir}
freeze_blocks: 0         # freeze the first k blocks (ViT) / stages (CNN); 0 = train all
freeze_stem: false       # authors: patch/position embeddings and pre-LN stay trainable | true: frozen with the k blocks
frozen: false            # freeze the whole backbone
img_size: 224
mean: [0.485, 0.456, 0.406]   # input normalization (the data pipeline applies it)
std: [0.229, 0.224, 0.225]
