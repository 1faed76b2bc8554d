# @package _global_
# The embedded benchmark's default: Monodepth2's ResNet-18 networks at a quarter of the channels at
# 96x64. The paper's protocol: only the in-air start comes before the rows (the fixed start
# starts/inair, the analogue of KITTI weights; conf/data/synthetic.yaml names it); every row then
# trains its whole underwater phase with its own loss. The steps and seeds per row are the pilot's
# choice (make pilot, reports/pilot/choice.json,
# docs/results.md#how-many-steps-and-seeds-a-pilot-before-any-verdict), at its constant learning
# rate: lr_step is the last step, so no drop. The seeds are the ones docs/preregistration.md registered.
model:
  encoder: resnet18
  decoder: monodepth2
  width: 0.25
  pose_width: 0.25
preprocess:
  width: 96
  height: 64
train:
  steps: 1000
  batch_size: 8
  lr: 0.0002
  lr_step: 1000
  checkpoint_every: 100
  log_every: 20
pretrain:
  steps: 800
  lr_step: 600
  frame_ids: [0, -2, 2]  # chosen on val (reports/choices.md)
  underwater_steps: 0
  underwater_lr_step: 1
augment:
  homomorphic:
    variants: 4              # filtered copies per training frame, for rows=paper's aug_authors: cached in every
                             # run, so that adding that row retrains none of the others
