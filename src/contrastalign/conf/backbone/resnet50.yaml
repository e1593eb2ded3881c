# ResNet-50 (Bottleneck [3, 4, 6, 3]) + GeneralizedLSSFPN to stride 8.
defaults:
  - resnet50_schema
  - _self_

_target_: contrastalign.models.camera.encoder.ImageEncoder
arch: resnet50
out_channels: 256  # BEVFusion neck width
stride: 8
pretrained: null   # local state dict (torchvision names; set strict=false to skip fc.*)
strict: true
