# DINO ViT-B/16 (Caron et al., 2021), self-supervised on ImageNet-1k; timm `vit_base_patch16_224.dino`. 85.8M parameters.
name: dino_vitb16
family: vit
pretrained: true
weights: null            # a local weight file; null = ${paths.weights_dir}/<name>.safetensors
weights_dir: ${paths.weights_dir}
freeze_blocks: 0         # freeze the first k blocks (ViT) / stages (CNN); 0 = train all
freeze_stem: false       # authors: patch/position embeddings and pre-LN stay trainable | true: frozen with the k blocks
frozen: false            # freeze the whole backbone
img_size: 224
mean: [0.485, 0.456, 0.406]   # input normalization (the data pipeline applies it)
std: [0.229, 0.224, 0.225]
