# @package _global_
# Real FLSea-VI canyons, split as the paper does; set data.flsea.root (or url + sha256). Every row of
# Table I and the two explanatory rows: the embedded benchmark's time budget does not bind here.
defaults:
  - override /rows: paper
data:
  source: flsea
  val_frames: 50
  train_only_scenes:         # poor ground truth: training only
    - horse_canyon
eval:
  test_frames: 150
  bg_scenes:                 # the paper computes BGerror on Tiny Canyon only
    - tiny_canyon
