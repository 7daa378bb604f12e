defaults: [_defaults]
name: dinov2_vitb14_reg4
