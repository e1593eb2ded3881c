# ResNet-18 (BasicBlock [2, 2, 2, 2]) + GeneralizedLSSFPN to stride 8.
defaults:
  - resnet18_schema
  - _self_

_target_: contrastalign.models.camera.encoder.ImageEncoder
arch: resnet18
out_channels: 256  # BEVFusion neck width
stride: 8
pretrained: null   # local state dict (torchvision names; set strict=false to skip fc.*)
strict: true
