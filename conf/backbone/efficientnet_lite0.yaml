defaults: [_defaults]
name: efficientnet_lite0
