# nuScenes in the raw layout: data=nuscenes data.root=/path/to/nuscenes data.version=v1.0-trainval
defaults:
  - nuscenes_schema
  - _self_
