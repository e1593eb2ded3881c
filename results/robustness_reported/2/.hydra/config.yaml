data:
  name: synthetic
  seed: 0
  num_train: 800
  num_val: 120
  image_height: ${image.height}
  image_width: ${image.width}
  cache_dir: ${oc.env:CONTRASTALIGN_CACHE,.cache/synthetic}
  world:
    radius_m: 50.0
    objects_mean: 30.0
    clutter_mean: 25.0
    classes:
      car:
        frequency: 0.44
        size:
        - 4.63
        - 1.96
        - 1.73
        size_std: 0.07
        moving_fraction: 0.4
        stopped_fraction: 0.15
        speed:
        - 3.0
        - 13.0
        dark_fraction: 0.15
      truck:
        frequency: 0.079
        size:
        - 6.74
        - 2.46
        - 2.73
        size_std: 0.18
        moving_fraction: 0.3
        stopped_fraction: 0.2
        speed:
        - 3.0
        - 11.0
        dark_fraction: 0.05
      bus:
        frequency: 0.0145
        size:
        - 11.0
        - 2.94
        - 3.47
        size_std: 0.08
        moving_fraction: 0.45
        stopped_fraction: 0.35
        speed:
        - 3.0
        - 10.0
        dark_fraction: 0.0
      trailer:
        frequency: 0.022
        size:
        - 12.01
        - 2.87
        - 3.82
        size_std: 0.15
        moving_fraction: 0.25
        stopped_fraction: 0.15
        speed:
        - 3.0
        - 10.0
        dark_fraction: 0.05
      construction_vehicle:
        frequency: 0.013
        size:
        - 6.37
        - 2.85
        - 3.19
        size_std: 0.12
        moving_fraction: 0.15
        stopped_fraction: 0.25
        speed:
        - 1.0
        - 4.0
        dark_fraction: 0.0
      pedestrian:
        frequency: 0.186
        size:
        - 0.73
        - 0.67
        - 1.77
        size_std: 0.07
        moving_fraction: 0.6
        stopped_fraction: 0.0
        speed:
        - 0.8
        - 1.8
        dark_fraction: 0.2
      motorcycle:
        frequency: 0.011
        size:
        - 2.11
        - 0.77
        - 1.47
        size_std: 0.08
        moving_fraction: 0.35
        stopped_fraction: 0.15
        speed:
        - 4.0
        - 13.0
        dark_fraction: 0.4
      bicycle:
        frequency: 0.0106
        size:
        - 1.7
        - 0.6
        - 1.28
        size_std: 0.07
        moving_fraction: 0.3
        stopped_fraction: 0.1
        speed:
        - 2.5
        - 6.0
        dark_fraction: 0.1
      traffic_cone:
        frequency: 0.087
        size:
        - 0.41
        - 0.41
        - 1.07
        size_std: 0.12
        moving_fraction: 0.0
        stopped_fraction: 0.0
        speed:
        - 0.0
        - 0.0
        dark_fraction: 0.0
      barrier:
        frequency: 0.136
        size:
        - 0.5
        - 2.5
        - 0.98
        size_std: 0.12
        moving_fraction: 0.0
        stopped_fraction: 0.0
        speed:
        - 0.0
        - 0.0
        dark_fraction: 0.0
    class_frequency_power: 0.0
    box_inset_m: 0.05
    night_fraction: 0.2
    frames_per_scene: 8
    keyframe_interval_s: 0.5
    max_lag_s: 1.0
    road_curvature_max: 0.004
    crossing_probability: 0.5
    lanes_per_direction:
    - 1
    - 2
    lane_width_m: 3.5
    parking_probability: 0.7
    parking_width_m: 2.5
    sidewalk_width_m: 3.5
    building_probability: 0.7
    ego_speed:
    - 2.0
    - 12.0
    ego_stopped_fraction: 0.2
    lidar_beams: 16
    lidar_elevation_deg:
    - -30.67
    - 10.67
    lidar_azimuth_steps: 1080
    lidar_max_range_m: 70.0
    lidar_range_noise_m: 0.02
    lidar_dropout: 0.05
    lidar_range_dropout: 0.6
    lidar_dark_dropout: 0.5
    image_noise_day: 3.0
    image_noise_night: 10.0
    night_ambient: 0.06
    night_light_range_m: 18.0
    appearance_class_separation: 0.9
    appearance_instance_variation: 0.15
  augment:
    enabled: true
    resize_lim:
    - 0.94
    - 1.11
    test_resize: 1.0
    bot_pct_lim:
    - 0.0
    - 0.0
    rot_lim_deg:
    - -5.4
    - 5.4
    image_flip: true
    rot_range:
    - -0.785398
    - 0.785398
    scale_range:
    - 0.9
    - 1.1
    translation_std: 0.5
    flip_x: true
    flip_y: true
    misalign_prob: 0.0
    misalign_mode: rigid
    misalign_rot_deg: 0.0
    misalign_trans_m: 0.0
    misalign_scale_max: 1.0
    lag_prob: 0.0
    lag_max_s: 0.0
  zero_fill_missing_images: false
  num_workers: 1
backbone:
  _target_: contrastalign.models.camera.encoder.ImageEncoder
  arch: tiny
  out_channels: 64
  stride: 8
  pretrained: null
  strict: true
  widths:
  - 16
  - 32
  - 64
  - 128
  blocks:
  - 1
  - 1
  - 1
view_transform:
  _target_: contrastalign.models.camera.depth_lss.DepthLSSTransform
  out_channels: 32
  image_size:
  - ${image.height}
  - ${image.width}
  feature_stride: ${backbone.stride}
  xbound: ${grid.xbound}
  ybound: ${grid.ybound}
  zbound: ${grid.zbound}
  dbound: ${grid.dbound}
  downsample: 1
  bev_pool: fused
  depth_loss_weight: 0.0
  depth_in_channels: 1
  dtransform_channels:
  - 8
  - 32
  - 64
  depthnet_channels: null
lidar:
  _target_: contrastalign.models.lidar.encoders.PillarEncoder
  point_cloud_range: ${grid.point_cloud_range}
  xbound: ${grid.xbound}
  ybound: ${grid.ybound}
  pillar_size: null
  max_points_per_pillar: 32
  max_pillars: 16000
  point_features: 5
  pfn_channels: 32
  backbone_channels:
  - 32
  - 64
  layer_nums:
  - 1
  - 1
  layer_strides:
  - 2
  - 2
  fpn_channels:
  - 32
  - 32
  upsample_strides:
  - 1.0
  - 2.0
fusion:
  _target_: contrastalign.models.fusion.contrastalign.ContrastAlignFusion
  tau: ${tau}
  k: ${k}
  temperature: ${temperature}
  loss_weight: 0.1
  loss_form: infonce
  match_threshold: 0.3
  embed_dim: 64
  embed_hidden: 128
  gt_rois: true
  gt_roi_jitter:
  - 0.3
  - 0.05
  - 0.05
  viz_score_threshold: 0.1
  oracle: none
  oracle_radius: 2.0
  out_channels: 64
  xbound: ${grid.xbound}
  ybound: ${grid.ybound}
  num_proposals: 50
  peak_kernel: 5
  proposal_channels: 32
  instance_channels: 32
  instance_loss_weight: 1.0
  splat_sigma_scale: 0.5
  splat_radius_cells: 4
  proposal_stride: 2
  instance_conv: sparse
  camera_dropout: 0.0
head:
  _target_: contrastalign.models.heads.transfusion.TransFusionHead
  xbound: ${grid.xbound}
  ybound: ${grid.ybound}
  num_classes: 10
  decoder:
    out_channels:
    - 64
    - 128
    layer_nums:
    - 1
    - 1
    layer_strides:
    - 1
    - 2
    fpn_out_channels:
    - 64
    - 64
    upsample_strides:
    - 1.0
    - 2.0
  hidden_channels: 32
  num_proposals: 50
  num_heads: 4
  ffn_channels: 64
  dropout: 0.0
  head_channels: 64
  peak_kernel: 3
  unsuppressed_classes:
  - pedestrian
  - traffic_cone
  cls_cost_weight: 0.15
  reg_cost_weight: 0.25
  iou_cost_weight: 0.25
  focal_alpha: 0.25
  focal_gamma: 2.0
  heatmap_alpha: 2.0
  heatmap_gamma: 4.0
  gaussian_overlap: 0.1
  min_radius: 2
  radius_rule: centerpoint
  code_weights:
  - 1.0
  - 1.0
  - 1.0
  - 1.0
  - 1.0
  - 1.0
  - 1.0
  - 1.0
  - 0.2
  - 0.2
  loss_heatmap_weight: 1.0
  loss_cls_weight: 1.0
  loss_bbox_weight: 0.25
  score_threshold: 0.0
  max_boxes: 50
align:
  _target_: contrastalign.models.align.stage.NoAlign
noise:
  kind: clean
  preset: dong2023
  severity: 1
  rot_deg: 0.0
  trans_m: 0.0
  rotation_mode: entries
  modality: camera
  lag_s: null
  seed: 0
trainer:
  max_steps: 900
  batch_size: 2
  num_workers: 1
  lr: 0.001
  weight_decay: 0.01
  pct_start: 0.4
  div_factor: 10.0
  final_div_factor: 1000.0
  grad_clip: 35.0
  autocast: none
  channels_last: false
  compile: false
  deterministic: false
  threads: 1
  checkpoint_every: 300
  eval_every: 0
  eval_samples: 32
  log_every: 10
  resume: null
  init_from: /work/runs/s0_pre/0/checkpoints/last.pt
  init_fuser: fresh
  init_camera_from: null
  progress: false
logger:
  tensorboard: true
  rerun: true
  rerun_frames: 4
  viz_every: 100
grid:
  xbound:
  - -51.2
  - 51.2
  - 0.8
  ybound:
  - -51.2
  - 51.2
  - 0.8
  zbound:
  - -10.0
  - 10.0
  - 20.0
  dbound:
  - 1.0
  - 52.0
  - 1.0
  point_cloud_range:
  - -51.2
  - -51.2
  - -5.0
  - 51.2
  - 51.2
  - 3.0
image:
  height: 128
  width: 352
eval:
  noise:
  - clean
  - spatial:dong2023:1
  - spatial:dong2023:2
  - spatial:dong2023:3
  - spatial:dong2023:4
  - spatial:dong2023:5
  - spatial:graphbev_code
  - temporal:1
  - temporal:2
  - temporal:3
  - temporal:4
  - temporal:5
  - temporal:3:lidar
  batch_size: 2
  num_workers: 1
  max_samples: null
  first_sample: 0
  seed: 0
  breakdown: true
  align_also: []
tau: 0.1
k: 8
temperature: 0.1
seed: 0
device: auto
