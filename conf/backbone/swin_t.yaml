# Swin-T + GeneralizedLSSFPN: the paper's camera backbone (BEVFusion swint_v0p075 values).
defaults:
  - swin_t_schema
  - _self_

arch: swin_t
