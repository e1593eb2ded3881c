# @package head
decoder:
  out_channels: [64, 128]
  layer_nums: [1, 1]
  layer_strides: [1, 2]
  fpn_out_channels: [64, 64]
  upsample_strides: [1, 2]
hidden_channels: 32
num_heads: 4
ffn_channels: 64
num_proposals: 50
dropout: 0.0
max_boxes: 50
