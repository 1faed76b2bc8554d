# Every knob of the pipeline, grouped by stage; validated when a stage starts. This file and the
# profiles beside it compose params.yaml: `dvc exp run -S data=flsea -S model=paper -S hardware=gpu`
# composes and runs (Hydra), `make params` writes params.yaml for `dvc repro`. Values marked ???
# come from the profiles: data=synthetic|flsea|folder, model=small|paper, hardware=cpu|gpu,
# profile=standard|quick (a smoke run of the same stages); the
# trained rows (ablations) from rows=claims|paper|full (a profile may choose them: data=folder trains full).
defaults:
  - _self_
  - rows: claims
  - data: synthetic
  - model: small
  - hardware: cpu
  - profile: standard

data:
  source: ???                # synthetic | flsea | folder
  val_frames: ???            # per scene, before the test frames
  train_only_scenes: ???     # wholly in train
  embedded_twin: false       # data without an in-air twin (flsea, folder): render the benchmark's twin
                             # scenes (data.synthetic) beside it, for the starts' in-air phase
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
    every: 1                 # frame step; auto: chosen from measured motion
  folder:
    path: null               # a folder of frames or a video file
    intrinsics: null         # intrinsics YAML of that camera
    every: 1                 # frame gap between a target and its sources (every frame kept); auto: from measured motion
    max_frames: null
    holdout: 0.1             # the last share of the frames, never trained on: where a run is scored without labels
  motion_target_px: 3.0      # every: auto aims at this median flow at the training size
  max_pixels: 50000000       # an image (or video frame) declaring more pixels is refused before it is decoded

preprocess:
  width: ???
  height: ???
  reference_width: 640       # the width the paper's pixel and frequency parameters refer to (its 640x480 input)

model:
  encoder: ???               # resnet18 | resnet34 | hrnet18 (DiffNet)
  decoder: ???               # monodepth2 | diffnet
  width: ???                 # channel multiplier (1.0 = the published networks)
  pose_width: ???
  min_depth: 0.1
  max_depth: 100.0
  pretrained: null           # an ImageNet file for the depth encoder when nothing else starts it:
                             # torchvision's resnet18-f37072fd.pth, or HRNet's hrnetv2_w18_imagenet_pretrained.pth
                             # for hrnet18 (docs/checkpoints.md#published-checkpoints)
  pose_pretrained: null      # torchvision's ResNet-18 file for the pose encoder (default: pretrained's,
                             # when the depth encoder is resnet18)

train:
  steps: ???
  batch_size: ???
  lr: ???
  lr_step: ???
  lr_gamma: 0.1
  frame_ids:
    - 0
    - -1
    - 1
  seeds:                     # every row once per seed; the tables show mean +- std (the registered seeds:
    - 1000                   # docs/preregistration.md; their count from the pilot's power rule)
    - 1001
    - 1002
  checkpoint_every: ???
  log_every: ???
  device: ???                # auto | cpu | cuda (the hardware profile's)
  precision: auto            # auto | bf16 | fp16 | fp32: auto is bf16 on a GPU that has it, fp16 on an older one, fp32 on CPU
  threads: ???
  workers: auto              # runs (seeds) of a stage trained side by side; auto: all at once on CPU, one per visible GPU
  init_from: null            # a Monodepth2/DiffNet-format checkpoint folder
  validate: true             # every checkpoint_every steps: the val split's self-supervised loss, and
                             # AbsRel, RMSE and a1 where it has ground truth (curves val/*)
  keep: last                 # the weights a row publishes: last | best (lowest val AbsRel, else val loss)

pretrain:                    # the rows' starts, Monodepth2's recipe (alpha 0.15, no additions)
  enabled: true
  seeds:                     # the seeds that get a start: train.init_from's copied, or (init_from null) one
    - 1000                   # trained per seed, seed s of every row starting from start s
    - 1001
    - 1002
  checkpoint_every: 100
  steps: ???                 # in air on the twin scenes: the embedded analogue of KITTI weights
  lr_step: ???
  frame_ids: ???             # the in-air phase's frame offsets (underwater, and the rows: train.frame_ids)
  smoothness: 0.001          # the starts' disparity smoothness, Monodepth2's (the rows': loss.smoothness)
  underwater_steps: ???      # then underwater on the training frames (0: none)
  underwater_lr_step: ???

pilot:                       # `make pilot`: the learning curve that fixes train.steps and train.seeds before any verdict is read
  row: baseline
  seeds:                     # from the fixed start (train.init_from), or each from its own start in pretrain.seeds
    - 200
    - 201
    - 202
  steps: 2400                # at train.lr, constant
  val_every: 100
  max_steps: 1400            # the most steps per row (docs/results.md#how-many-steps-and-seeds-a-pilot-before-any-verdict)
  train_minutes: 45          # what training every row may take on the pilot's machine: caps the seeds, so that make repro
                             # stays within 90 minutes on the slower machine (docs/preregistration.md)

loss:
  alpha: 0.1                 # L1 weight; 1 - alpha goes to SSIM
  smoothness: 0.0001         # the rows' disparity smoothness, chosen on val (reports/choices.md)
  automask: false            # Monodepth2 masks pixels the identity warp explains; underwater that
                             # starves training (docs/results.md#why-automasking-is-off). true: Monodepth2
  lvw:
    enabled: false
    kernel: 25
    normalize: image         # image | batch (the authors' code)
    weight_identity: true
    mean_one: false          # true: each image's weights rescaled to mean 1 (the lvw_control row)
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
    cutoff_range:            # F0 as a fraction of each axis's Nyquist frequency, the same share of the
      - 0.0                  # spectrum at any size: the paper's U(0, 250) bins at 640 wide is U(0, 250/320)
      - 0.78125
    order: 2
    p: 1.0
    apply_to: input          # input | input_and_target (the authors' code)
    variants: 0              # filtered copies cached per training frame: only apply_to input_and_target reads them

uwnet:                       # the UW-Net row of Table I (Gupta and Mitra, ICIP 2019): unpaired domain transfer
  enabled: false             # `dvc exp run -S uwnet.enabled=true` trains it
  steps: 600                 # about 24 minutes on 2 cores (a step of batch 4 takes ~2.4 s)
  batch_size: 4
  lr: 0.0001                 # the authors' code
  cycle_weight: 5.0          # the authors' code (CycleGAN: 10)
  max_depth: 15.0            # the RGB-D depth that the depth channel's +1 stands for
  pool_size: 50
  blocks: 5                  # FC-DenseNet56: 5 dense blocks down and up, growth 12
  growth: 12
  head: 32                   # residual head channels (the authors: 128)
  checkpoint_every: 200
  rgbd:
    path: null               # a folder with rgb/ and depth/; null: the in-air twin of data.train_only_scenes
    depth_scale: 1.0         # metres per stored depth unit (0.001 for millimetre PNGs)

eval:
  test_frames: ???           # per scene, the last ones
  min_depth: 0.001
  max_depth: 80.0
  bg_scenes: ???             # empty: every scene with background masks
  batch_size: 16
  zero_shot:                 # a zero-shot comparison row's weights folder by name (src/uwdepth/comparisons.py)
    depth_anything: null     # a Depth Anything V2 folder saved by save_pretrained (the foundation extra)

report:
  preview_frames: 4
  max_frame_gap: 6

hardware:                    # GPUs beyond train.device and train.workers (docs/gpus.md)
  nproc_per_node: 1          # > 1 (or nnodes > 1): each training run is one DDP run launched through torchrun,
  nnodes: 1                  # train.batch_size the global batch split across the ranks, train.lr applied to it
  rdzv_endpoint: null        # host:port where the nodes meet, when nnodes > 1
  gpu_locks: null            # a folder all queued experiments see: each GPU stage takes one free GPU there
