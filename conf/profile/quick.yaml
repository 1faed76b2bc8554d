# @package _global_
# A smoke run of the same pipeline, about 10 minutes on 2 cores: every stage, fewer steps and two
# seeds. The report says it is one (its steps are not the pilot's), and its verdicts are not evidence.
train:
  steps: 120
  lr_step: 120
  checkpoint_every: 40
  seeds:
    - 0
    - 1
pretrain:
  steps: 200
  lr_step: 150
  seeds:
    - 0
    - 1
