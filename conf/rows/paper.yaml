# @package _global_
# Every trained row of the paper's Table I, and one control: the claims' rows (claims.yaml) plus the
# two rows no claim compares and the LVW control.
defaults:
  - claims
  - _self_
ablations:
  lvw_aug:  {loss: {alpha: 0.1, lvw: {enabled: true}},                  augment: {homomorphic: {enabled: true}}}
  corr_aug: {loss: {alpha: 0.1, corr: {enabled: true}},                 augment: {homomorphic: {enabled: true}}}
  # A control, not a paper row: LVW's pattern with its weights at mean 1 per image, so that the
  # reprojection term keeps its size against smoothness (docs/results.md#the-protocol-the-papers-per-row).
  lvw_control: {loss: {alpha: 0.1, lvw: {enabled: true, mean_one: true}}}
