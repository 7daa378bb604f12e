defaults: [_defaults]
name: dinov2_vits14_imgfocus
