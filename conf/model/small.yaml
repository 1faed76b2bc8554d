# @package _global_
# The embedded benchmark's default: Monodepth2's ResNet-18 networks at a quarter of the channels at
# 96x64. The paper's protocol: only the in-air start comes before the rows (pretrain, the analogue of
# KITTI weights, one start per seed); every row then trains its whole underwater phase with its own
# loss. The steps per row are the learning-curve pilot's choice (make pilot, reports/pilot/choice.json,
# docs/results.md#how-many-steps-a-learning-curve-pilot-before-any-verdict), at its constant learning rate: lr_step is the last step, so no drop.
model:
  encoder: resnet18
  decoder: monodepth2
  width: 0.25
  pose_width: 0.25
preprocess:
  width: 96
  height: 64
train:
  steps: 1400
  batch_size: 8
  lr: 0.0002
  lr_step: 1400
  checkpoint_every: 100
  log_every: 20
pretrain:
  steps: 800
  lr_step: 600
  underwater_steps: 0
  underwater_lr_step: 1
