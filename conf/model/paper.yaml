# @package _global_
# The paper's configuration: HRNet-18 with DiffNet's decoder at full width, the authors' 640x480
# input, their effective learning rate (Adam at 5e-5), batch 8, and Monodepth2's schedule of 20
# epochs with the step at 15 over FLSea's 8778 training frames. The paper starts from KITTI-trained
# weights: point train.init_from at a published folder. Meant for a GPU (hardware=gpu).
model:
  encoder: hrnet18
  decoder: diffnet
  width: 1.0
  pose_width: 1.0
preprocess:
  width: 640
  height: 480
train:
  steps: 21950
  batch_size: 8
  lr: 5.0e-05
  lr_step: 16460
  checkpoint_every: 500
  log_every: 50
  init_from: null            # the benchmark's fixed start is the small networks': name a published folder here
pretrain:                    # the paper starts every row from published weights (train.init_from)
  steps: 2000
  lr_step: 1500
  frame_ids: [0, -1, 1]
  underwater_steps: 0
  underwater_lr_step: 1
