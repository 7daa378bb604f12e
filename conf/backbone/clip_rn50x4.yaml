defaults: [_defaults]
name: clip_rn50x4
