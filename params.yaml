data:
  source: synthetic
  val_frames: 10
  train_only_scenes:
  - canyon_1
  embedded_twin: false
  synthetic:
    seed: 0
    scenes: 4
    frames: 200
    width: 192
    height: 120
    water:
    - coastal
    - oceanic
    - green
    - turbid
    speed: 0.25
    vehicle_light_scenes:
    - 2
  flsea:
    root: null
    url: null
    sha256: null
    scenes:
    - flatiron
    - horse_canyon
    - tiny_canyon
    - u_canyon
    calibration: null
    every: 1
  folder:
    path: null
    intrinsics: null
    every: 1
    max_frames: null
    holdout: 0.1
  motion_target_px: 3.0
  max_pixels: 50000000
preprocess:
  width: 96
  height: 64
  reference_width: 640
model:
  encoder: resnet18
  decoder: monodepth2
  width: 0.25
  pose_width: 0.25
  min_depth: 0.1
  max_depth: 100.0
  pretrained: null
  pose_pretrained: null
train:
  steps: 1000
  batch_size: 8
  lr: 0.0002
  lr_step: 1000
  lr_gamma: 0.1
  frame_ids:
  - 0
  - -1
  - 1
  seeds:
  - 1000
  - 1001
  - 1002
  checkpoint_every: 100
  log_every: 20
  device: cpu
  precision: auto
  threads: null
  workers: auto
  init_from: starts/inair
  validate: true
  keep: last
pretrain:
  enabled: true
  seeds:
  - 1000
  - 1001
  - 1002
  checkpoint_every: 100
  steps: 800
  lr_step: 600
  frame_ids:
  - 0
  - -2
  - 2
  smoothness: 0.001
  underwater_steps: 0
  underwater_lr_step: 1
pilot:
  row: baseline
  seeds:
  - 200
  - 201
  - 202
  steps: 2400
  val_every: 100
  max_steps: 1400
  train_minutes: 45
loss:
  alpha: 0.1
  smoothness: 0.0001
  automask: false
  lvw:
    enabled: false
    kernel: 25
    normalize: image
    weight_identity: true
    mean_one: false
  corr:
    enabled: false
    weight: 1.0e-05
    reduce: image
augment:
  color_jitter: true
  flip: true
  homomorphic:
    enabled: false
    variant: paper
    cutoff_range:
    - 0.0
    - 0.78125
    order: 2
    p: 1.0
    apply_to: input
    variants: 4
uwnet:
  enabled: false
  steps: 600
  batch_size: 4
  lr: 0.0001
  cycle_weight: 5.0
  max_depth: 15.0
  pool_size: 50
  blocks: 5
  growth: 12
  head: 32
  checkpoint_every: 200
  rgbd:
    path: null
    depth_scale: 1.0
eval:
  test_frames: 30
  min_depth: 0.001
  max_depth: 80.0
  bg_scenes: []
  batch_size: 16
  zero_shot:
    depth_anything: null
report:
  preview_frames: 4
  max_frame_gap: 6
hardware:
  nproc_per_node: 1
  nnodes: 1
  rdzv_endpoint: null
  gpu_locks: null
ablations:
  baseline:
    loss:
      alpha: 0.15
  alpha:
    loss:
      alpha: 0.1
  corr:
    loss:
      alpha: 0.1
      corr:
        enabled: true
  lvw:
    loss:
      alpha: 0.1
      lvw:
        enabled: true
  aug:
    loss:
      alpha: 0.1
    augment:
      homomorphic:
        enabled: true
  corr_lvw:
    loss:
      alpha: 0.1
      lvw:
        enabled: true
      corr:
        enabled: true
  full:
    loss:
      alpha: 0.1
      lvw:
        enabled: true
      corr:
        enabled: true
    augment:
      homomorphic:
        enabled: true
