# @package _global_
# The rows that the paper's claims (a)-(f) compare, seven of Table I's nine: the default run. Ten
# rows took 75.6 minutes on a slow 2-core machine, over the 60-minute budget; the rule is fewer rows,
# not fewer steps (README, Results). -S rows=paper adds the other two rows of Table I and the LVW
# control without retraining these. Each row overrides any keys of loss and augment.
ablations:
  baseline: {loss: {alpha: 0.15}}
  alpha:    {loss: {alpha: 0.1}}
  corr:     {loss: {alpha: 0.1, corr: {enabled: true}}}
  lvw:      {loss: {alpha: 0.1, lvw: {enabled: true}}}
  aug:      {loss: {alpha: 0.1},                                        augment: {homomorphic: {enabled: true}}}
  corr_lvw: {loss: {alpha: 0.1, lvw: {enabled: true}, corr: {enabled: true}}}
  full:     {loss: {alpha: 0.1, lvw: {enabled: true}, corr: {enabled: true}}, augment: {homomorphic: {enabled: true}}}
