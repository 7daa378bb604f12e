# CLIP ViT-B/32 image tower (Radford et al., 2021), OpenAI weights; open_clip `ViT-B-32-quickgelu`. 88.2M parameters.
name: clip_vitb32
family: vit
pretrained: true
weights: null            # a local weight file; null = ${paths.weights_dir}/<name>.safetensors
weights_dir: ${paths.weights_dir}
freeze_blocks: 0         # freeze the first k blocks (ViT) / stages (CNN); 0 = train all
freeze_stem: false       # authors: patch/position embeddings and pre-LN stay trainable | true: frozen with the k blocks
ln_post: false           # authors (HF CLIPVisionModel.last_hidden_state): tokens before the final LayerNorm | true: after
frozen: false            # freeze the whole backbone
img_size: 224
mean: [0.48145466, 0.4578275, 0.40821073]   # input normalization (the data pipeline applies it)
std: [0.26862954, 0.26130258, 0.27577711]
