# Swin-T + GeneralizedLSSFPN: the paper's camera backbone (BEVFusion swint_v0p075 values).
defaults:
  - swin_t_schema
  - _self_

_target_: contrastalign.models.camera.encoder.ImageEncoder
arch: swin_t
embed_dim: 96
depths: [2, 2, 6, 2]
num_heads: [3, 6, 12, 24]
window_size: 7
patch_size: 4
mlp_ratio: 4.0
qkv_bias: true
drop_path_rate: 0.2
attn_drop_rate: 0.0
out_channels: 256  # BEVFusion GeneralizedLSSFPN, in_channels [192, 384, 768]
stride: 8          # 256 x 704 -> 32 x 88
pretrained: null
strict: true
