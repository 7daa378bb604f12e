defaults: [_defaults]
name: laion_vitb16
ln_post: false           # as the paper's CLIP ViTs: tokens before the final LayerNorm | true: after
