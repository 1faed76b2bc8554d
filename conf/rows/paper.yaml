# @package _global_
# The trained rows of the paper's Table I, and one control: each overrides any keys of loss and augment.
ablations:
  baseline: {loss: {alpha: 0.15}}
  alpha:    {loss: {alpha: 0.1}}
  corr:     {loss: {alpha: 0.1, corr: {enabled: true}}}
  lvw:      {loss: {alpha: 0.1, lvw: {enabled: true}}}
  aug:      {loss: {alpha: 0.1},                                        augment: {homomorphic: {enabled: true}}}
  lvw_aug:  {loss: {alpha: 0.1, lvw: {enabled: true}},                  augment: {homomorphic: {enabled: true}}}
  corr_aug: {loss: {alpha: 0.1, corr: {enabled: true}},                 augment: {homomorphic: {enabled: true}}}
  corr_lvw: {loss: {alpha: 0.1, lvw: {enabled: true}, corr: {enabled: true}}}
  full:     {loss: {alpha: 0.1, lvw: {enabled: true}, corr: {enabled: true}}, augment: {homomorphic: {enabled: true}}}
  # A control, not a paper row: LVW's pattern with its weights at mean 1 per image, so that the
  # reprojection term keeps its size against smoothness (README: what LVW does at 96 px).
  lvw_control: {loss: {alpha: 0.1, lvw: {enabled: true, mean_one: true}}}
