defaults: [_defaults]
name: siglip2_vitb16
