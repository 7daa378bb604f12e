defaults: [_defaults]
name: dinov3_convnext_b
