defaults: [_defaults]
name: dino_vitb16
