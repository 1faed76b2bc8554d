# @package _global_
# CUDA GPUs: train.precision auto (bf16 where the card has it, else fp16 with a gradient scaler);
# train.workers auto trains one seed per visible GPU (docs/gpus.md).
# hardware.nproc_per_node > 1 trains each run over that many GPUs through torchrun instead.
train:
  device: cuda
  threads: null
eval:
  batch_size: 32
