# Every knob of the pipeline, grouped by stage. Validated when a stage starts.
data:
  source: synthetic          # synthetic | flsea | folder
  val_frames: 10             # per scene, before the test frames (FLSea: 50)
  train_only_scenes:         # wholly in train (FLSea: horse_canyon)
    - canyon_1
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
    speed: 0.25              # metres per frame: a few pixels of motion at 96x64
    vehicle_light_scenes:
      - 2
  flsea:
    root: null               # an extracted FLSea-VI copy holding canyons/
    url: null                # or an archive to fetch ...
    sha256: null             # ... with its checksum
    scenes:
      - flatiron
      - horse_canyon
      - tiny_canyon
      - u_canyon
    calibration: null        # intrinsics YAML; default: the published canyons values
  folder:
    path: null               # a folder of frames or a video file
    intrinsics: null         # intrinsics YAML of that camera
    every: 1
    max_frames: null

preprocess:
  width: 96
  height: 64

model:
  encoder: resnet18          # resnet18 | resnet34 | hrnet18 (DiffNet)
  decoder: monodepth2        # monodepth2 | diffnet
  width: 0.25                # channel multiplier (1.0 = the published networks)
  pose_width: 0.25
  min_depth: 0.1
  max_depth: 100.0

train:
  steps: 400
  batch_size: 8
  lr: 0.0002
  lr_step: 300
  lr_gamma: 0.1
  frame_ids:
    - 0
    - -1
    - 1
  seeds:
    - 0
  checkpoint_every: 100
  log_every: 20
  device: auto               # auto | cpu | cuda
  threads: null
  init_from: null            # a Monodepth2/DiffNet-format checkpoint folder

pretrain:
  enabled: true
  steps: 400

loss:
  alpha: 0.1                 # L1 weight; 1 - alpha goes to SSIM
  smoothness: 0.001
  automask: true
  lvw:
    enabled: false
    kernel: 25
    normalize: image         # image | batch (the authors' code)
    weight_identity: true
  corr:
    enabled: false
    weight: 0.00001
    reduce: image            # image | batch (the authors' code)

augment:
  color_jitter: true
  flip: true
  homomorphic:
    enabled: false
    variant: paper           # paper | authors
    cutoff_range:
      - 0.0
      - 250.0
    order: 2
    p: 1.0
    apply_to: input          # input | input_and_target (the authors' code)
    variants: 4

ablations:                   # the trained rows of the paper's Table I
  baseline: {alpha: 0.15, lvw: false, corr: false, aug: false}
  alpha: {alpha: 0.1, lvw: false, corr: false, aug: false}
  corr: {alpha: 0.1, lvw: false, corr: true, aug: false}
  lvw: {alpha: 0.1, lvw: true, corr: false, aug: false}
  aug: {alpha: 0.1, lvw: false, corr: false, aug: true}
  lvw_aug: {alpha: 0.1, lvw: true, corr: false, aug: true}
  corr_aug: {alpha: 0.1, lvw: false, corr: true, aug: true}
  corr_lvw: {alpha: 0.1, lvw: true, corr: true, aug: false}
  full: {alpha: 0.1, lvw: true, corr: true, aug: true}

eval:
  test_frames: 30            # per scene, the last ones (FLSea: 150)
  min_depth: 0.001
  max_depth: 80.0
  bg_scenes: []              # empty: every scene with background masks
  batch_size: 16

report:
  preview_frames: 4
  max_frame_gap: 6
