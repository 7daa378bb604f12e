defaults: [_defaults]
name: tiny_resnet
pretrained: false        # for tests and demos: random init by default
