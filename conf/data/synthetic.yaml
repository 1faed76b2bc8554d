# @package _global_
# The embedded benchmark (the default): rendered canyons in FLSea's layout, nothing to download.
data:
  source: synthetic
  val_frames: 10             # per scene, before the test frames
  train_only_scenes:         # wholly in train: its in-air twin is also UW-Net's RGB-D set
    - canyon_1
train:
  init_from: starts/inair    # the fixed start (make start, committed): every row and seed fine-tunes from it;
                             # null trains a start per seed instead (pretrain.seeds), the robustness check
eval:
  test_frames: 30            # per scene, the last ones
  bg_scenes: []              # empty: every scene with background masks
