# @package _global_
# The rows that the paper's claims (a)-(f) compare, seven of Table I's nine: the default run. Fewer
# rows rather than fewer steps keeps the run in its budget (docs/results.md#the-protocol-the-papers-one-fixed-start). -S rows=paper adds the
# other two rows of Table I and the LVW control without retraining these. Each row overrides any
# keys of loss and augment.
ablations:
  baseline: {loss: {alpha: 0.15}}
  alpha:    {loss: {alpha: 0.1}}
  corr:     {loss: {alpha: 0.1, corr: {enabled: true}}}
  lvw:      {loss: {alpha: 0.1, lvw: {enabled: true}}}
  aug:      {loss: {alpha: 0.1},                                        augment: {homomorphic: {enabled: true}}}
  corr_lvw: {loss: {alpha: 0.1, lvw: {enabled: true}, corr: {enabled: true}}}
  full:     {loss: {alpha: 0.1, lvw: {enabled: true}, corr: {enabled: true}}, augment: {homomorphic: {enabled: true}}}
