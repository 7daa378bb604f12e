defaults: [_defaults]
name: efficientnetv2_m
