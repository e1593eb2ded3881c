# ResNet-50 (Bottleneck [3, 4, 6, 3]) + GeneralizedLSSFPN to stride 8.
defaults:
  - resnet50_schema
  - _self_

arch: resnet50
