# ResNet-18 (BasicBlock [2, 2, 2, 2]) + GeneralizedLSSFPN to stride 8.
defaults:
  - resnet18_schema
  - _self_

arch: resnet18
