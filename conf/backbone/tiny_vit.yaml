defaults: [_defaults]
name: tiny_vit
pretrained: false        # for tests and demos: random init by default
