"""Run by test_train under torchrun: two gloo ranks train a few steps, then compare weights."""

import sys
from pathlib import Path

import torch
import torch.distributed as dist

from uwdepth.config import AugmentConfig, LossConfig, ModelConfig
from uwdepth.data.cache import Cache
from uwdepth.method.train import RunConfig, train
from uwdepth.models.build import build_networks

cache_dir, out = Path(sys.argv[1]), Path(sys.argv[2])
run = RunConfig(model=ModelConfig(width=0.25, pose_width=0.25), loss=LossConfig(automask=True), augment=AugmentConfig(),
                steps=3, batch_size=4, log_every=1, checkpoint_every=10, device="cpu")
nets = build_networks(run.model)
before = torch.cat([p.detach().flatten() for p in nets.depth.parameters()]).clone()
train(run, Cache(cache_dir), out / "weights", out / "ck", progress=False, networks=nets)
rank, world = dist.get_rank(), dist.get_world_size()
after = torch.cat([p.detach().flatten() for p in list(nets.depth.parameters()) + list(nets.pose.parameters())])
gathered = [torch.zeros_like(after) for _ in range(world)]
dist.all_gather(gathered, after)
moved = not torch.equal(before, after[: before.numel()])
if rank == 0:
    in_sync = all(torch.equal(gathered[0], g) for g in gathered[1:])
    print(f"world {world}, weights moved: {moved}, max difference {max(float((gathered[0] - g).abs().max()) for g in gathered)}")
    if in_sync and moved:
        print("ranks in sync")
dist.destroy_process_group()
