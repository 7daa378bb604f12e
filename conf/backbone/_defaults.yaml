# The keys every backbone shares. conf/backbone/<name>.yaml names a registry entry (BACKBONES in
# geo_transfer/models/backbones/registry.py: model id, family, tags; normalization from the library's config)
# and sets only what differs, e.g. `ln_post` for the CLIP ViTs; docs/extending.md adds one.
name: ???
pretrained: true
weights: null            # a local weight file; null = ${paths.weights_dir}/<name>.safetensors
weights_dir: ${paths.weights_dir}
freeze_blocks: 0         # freeze the first k blocks (ViT) / stages (CNN); 0 = train all
freeze_stem: false       # authors: patch/position embeddings and pre-LN stay trainable | true: frozen with the k blocks
frozen: false            # freeze the whole backbone
img_size: ${backbone_spec:${backbone.name},img_size}   # input side, px: the registry's (the paper's 224); a ViT also runs at e.g. 384
