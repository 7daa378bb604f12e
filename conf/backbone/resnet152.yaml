defaults: [_defaults]
name: resnet152
