defaults: [_defaults]
name: clip_vitb32
ln_post: false           # authors (HF CLIPVisionModel.last_hidden_state): tokens before the final LayerNorm | true: after
