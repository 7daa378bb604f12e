defaults: [_defaults]
name: laion_convnext_b
