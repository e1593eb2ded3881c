# @package head
decoder:
  out_channels: [64, 128]
  layer_nums: [1, 1]
  layer_strides: [1, 2]
  fpn_out_channels: [64, 64]
  upsample_strides: [1, 2]
shared_channels: 32
head_channels: 32
num_peaks: 100
max_boxes: 100
