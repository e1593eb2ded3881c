# nuScenes in the raw layout: data=nuscenes data.root=/path/to/nuscenes data.version=v1.0-trainval
# (reader: contrastalign/data/nuscenes.py; schema: contrastalign/config/data.py; docs/data.md).
defaults:
  - nuscenes_schema
  - _self_

image_height: ${image.height}  # rendered / loaded image size = the model input size
image_width: ${image.width}

augment:
  # BEVFusion's ImageAug3D on 900x1600 -> 256x704: resize [0.38, 0.55] (train) and 0.48 (test),
  # written relative to the width-fit scale 704/1600 = 0.44 (see config/data.py).
  resize_lim: [0.863636, 1.25]
  test_resize: 1.090909
  bot_pct_lim: [0.0, 0.0]
  rot_lim_deg: [-5.4, 5.4]
