# @package _global_
# A laptop or a CPU server: every core, the runs of a stage side by side where that is faster.
# The CPU also on a machine with a GPU: hardware=gpu is the choice that trains there.
train:
  device: cpu
  threads: null
