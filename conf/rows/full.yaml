# @package _global_
# One row: the paper's full method (alpha 0.1, L_corr, LVW, homomorphic augmentation), what a lab
# training on its own dive wants. -S rows=paper trains every row of Table I instead.
ablations:
  full: {loss: {alpha: 0.1, lvw: {enabled: true}, corr: {enabled: true}}, augment: {homomorphic: {enabled: true}}}
