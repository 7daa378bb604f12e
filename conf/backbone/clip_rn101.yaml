# CLIP ResNet-101 image tower (Radford et al., 2021), OpenAI weights; open_clip `RN101-quickgelu`. 56.4M parameters (attention pool included).
name: clip_rn101
family: cnn
pretrained: true
weights: null            # a local weight file; null = ${paths.weights_dir}/<name>.safetensors
weights_dir: ${paths.weights_dir}
freeze_blocks: 0         # freeze the first k blocks (ViT) / stages (CNN); 0 = train all
freeze_stem: false       # authors: patch/position embeddings and pre-LN stay trainable | true: frozen with the k blocks
frozen: false            # freeze the whole backbone
img_size: 224
mean: [0.48145466, 0.4578275, 0.40821073]   # input normalization (the data pipeline applies it)
std: [0.26862954, 0.26130258, 0.27577711]
