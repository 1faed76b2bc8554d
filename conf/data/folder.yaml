# @package _global_
# A lab's own footage: a folder of frames or a video; set data.folder.path and data.folder.intrinsics.
# Without ground truth it trains only (the evaluate stages say so); the frame step is chosen from
# the measured motion. One model of the dive by default: the full method's row, one seed, started
# from the benchmark's in-air twin rendered beside the footage (train.init_from: a published
# Monodepth2 or DiffNet folder instead). -S rows=paper -S 'train.seeds=[0,1,2]' trains every row.
defaults:
  - override /rows: full
data:
  source: folder
  val_frames: 0
  train_only_scenes: []
  embedded_twin: true
  folder:
    every: auto
train:
  seeds:
    - 0
eval:
  test_frames: 30
  bg_scenes: []
pretrain:
  enabled: true
  seeds:
    - 0
