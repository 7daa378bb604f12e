defaults: [_defaults]
name: dinov3_vitb16
