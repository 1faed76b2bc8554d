# @package _global_
# A lab's own footage: a folder of frames or a video; set data.folder.path and data.folder.intrinsics.
# Without ground truth it trains only (the evaluate stages say so); the frame step is chosen from
# the measured motion.
data:
  source: folder
  val_frames: 0
  train_only_scenes: []
  folder:
    every: auto
eval:
  test_frames: 30
  bg_scenes: []
pretrain:                    # own footage has no in-air twin: the rows start from random weights unless
  enabled: false             # train.init_from (a published folder) or model.pretrained names a start
