defaults: [_defaults]
name: clip_rn101
