defaults: [_defaults]
name: laion_vitb16
ln_post: false           # as our CLIP ViTs (clip_vitb16 follows the authors' HF last_hidden_state): tokens before the final LayerNorm | true: after
