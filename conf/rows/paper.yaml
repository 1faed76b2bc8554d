# @package _global_
# Every trained row of the paper's Table I and two explanatory rows: the claims' rows (claims.yaml),
# the two rows no claim compares, the LVW control and the authors' homomorphic variant. The
# explanatory rows explain a verdict and decide none (docs/preregistration.md).
defaults:
  - claims
  - _self_
ablations:
  lvw_aug:  {loss: {alpha: 0.1, lvw: {enabled: true}},                  augment: {homomorphic: {enabled: true}}}
  corr_aug: {loss: {alpha: 0.1, corr: {enabled: true}},                 augment: {homomorphic: {enabled: true}}}
  # A control, not a paper row: LVW's pattern with its weights at mean 1 per image, so that the
  # reprojection term keeps its size against smoothness (docs/results.md#the-protocol-the-papers-one-fixed-start).
  lvw_control: {loss: {alpha: 0.1, lvw: {enabled: true, mean_one: true}}}
  # Explanatory, not a paper row: the homomorphic filter as the authors' code applies it (YCrCb,
  # emphasis filter, D0 from their list, p 0.9, on the network input and the loss targets alike),
  # read from the filtered copies preprocess caches (the default size caches them in every run, conf/model/small.yaml).
  aug_authors: {loss: {alpha: 0.1}, augment: {homomorphic: {enabled: true, variant: authors, p: 0.9, apply_to: input_and_target}}}
augment:
  homomorphic:
    variants: 4              # filtered copies per training frame for aug_authors (at 640x480, four copies of every frame on disk)
