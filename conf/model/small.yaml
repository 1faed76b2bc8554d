# @package _global_
# The embedded benchmark's default: Monodepth2's ResNet-18 networks at a quarter of the channels at
# 96x64. The paper's protocol: only the in-air start is shared (pretrain, the analogue of KITTI
# weights); every row then trains its whole underwater phase with its own loss. The steps per row
# were fixed from the 60-minute budget and a pilot of the baseline alone (README: the protocol).
model:
  encoder: resnet18
  decoder: monodepth2
  width: 0.25
  pose_width: 0.25
preprocess:
  width: 96
  height: 64
train:
  steps: 320
  batch_size: 8
  lr: 0.0002
  lr_step: 240
  checkpoint_every: 40
  log_every: 20
pretrain:
  steps: 800
  lr_step: 600
  underwater_steps: 0
  underwater_lr_step: 1
