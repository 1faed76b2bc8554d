"""UW-Net's training: unpaired domain transfer between RGB-D and underwater images (CycleGAN-style).

Each step draws a batch of underwater frames and, independently, a batch of RGB-D frames
(nothing is paired), then updates, as the authors' code does, the generators against the
discriminators (LSGAN, cycle consistency over all channels, depth included) and each
discriminator against real images and a history of generated ones. Every random draw of step
k comes from generators seeded by (seed, k), and the image histories are part of the
checkpoint, so a run resumed after a kill ends with the same weights as an uninterrupted one.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np
import torch

from uwdepth import codebase
from uwdepth.errors import UwdepthError
from uwdepth.method.loop import Checkpoint, Schedule, resumable_loop
from uwdepth.models.checkpoint import STATE_FILE
from uwdepth.models.uwnet import UWNet, channel_from_depth, depth_from_channel

WEIGHTS_FILE = "uwnet.pth"


@dataclass(frozen=True)
class UwnetRun:
    """One UW-Net training run, built by the stage from the validated uwnet params."""

    steps: int = 2000
    batch_size: int = 4
    lr: float = 1e-4
    cycle_weight: float = 5.0
    max_depth: float = 15.0
    pool_size: int = 50
    blocks: int = 5
    growth: int = 12
    head: int = 32  # the authors' 128 puts most of a CPU step into the full-resolution residual head
    seed: int = 0
    checkpoint_every: int = 200
    log_every: int = 20

    def networks(self) -> UWNet:
        return UWNet(blocks=self.blocks, growth=self.growth, head=self.head)


def lsgan(scores: torch.Tensor, real: bool) -> torch.Tensor:
    """Least-squares GAN loss: mean (D - 1)^2 for real targets, mean D^2 for fake ones."""
    return ((scores - 1) ** 2).mean() if real else (scores**2).mean()


def cycle_loss(original: torch.Tensor, cycled: torch.Tensor) -> torch.Tensor:
    """L1 cycle consistency over every channel (RGB-D: the depth channel counts like a colour)."""
    return (original - cycled).abs().mean()


class ImageHistory:
    """The discriminators' pool of earlier fakes (Shrivastava et al.): with probability 0.5 a
    generated image is swapped for a stored one, so a discriminator does not chase the latest
    generator alone. The stored images are part of the checkpoint."""

    def __init__(self, size: int) -> None:
        self.size = size
        self.images: list[torch.Tensor] = []

    def query(self, batch: torch.Tensor, rng: np.random.Generator) -> torch.Tensor:
        """batch: [B,C,H,W] fakes (detached). Returns what the discriminator sees, [B,C,H,W]."""
        if self.size == 0:
            return batch
        out = []
        for image in batch:
            image = image.detach().clone()
            if len(self.images) < self.size:
                self.images.append(image)
                out.append(image)
            elif rng.random() < 0.5:
                k = int(rng.integers(len(self.images)))
                out.append(self.images[k])
                self.images[k] = image
            else:
                out.append(image)
        return torch.stack(out)


def to_unit(images: np.ndarray) -> torch.Tensor:
    """uint8 [B,H,W,3] -> float [B,3,H,W] in [-1, 1]."""
    return torch.from_numpy(np.ascontiguousarray(images)).permute(0, 3, 1, 2).float().div(127.5).sub(1)


def rgbd_batch(rgb: np.ndarray, depth: np.ndarray, max_depth: float) -> torch.Tensor:
    """RGB uint8 [B,H,W,3] and depth metres [B,H,W] -> RGB-D [B,4,H,W] in [-1, 1]."""
    return torch.cat([to_unit(rgb), channel_from_depth(torch.from_numpy(np.ascontiguousarray(depth))[:, None],
                                                       max_depth)], 1)


def training_step(nets: UWNet, water: torch.Tensor, rgbd: torch.Tensor, cycle_weight: float,
                  histories: tuple[ImageHistory, ImageHistory], *, rng: np.random.Generator,
                  optimizers: tuple[torch.optim.Optimizer, torch.optim.Optimizer]) -> dict[str, float]:
    """One update of the generators, then of the discriminators. water: [B,3,H,W]; rgbd: [B,4,H,W]."""
    gen_opt, disc_opt = optimizers
    fake_rgbd = nets.to_rgbd(water)
    fake_water = nets.to_water(rgbd)
    cycle = cycle_loss(water, nets.to_water(fake_rgbd)) + cycle_loss(rgbd, nets.to_rgbd(fake_water))
    adversarial = lsgan(nets.judge_rgbd(fake_rgbd), True) + lsgan(nets.judge_water(fake_water), True)
    generator = adversarial + cycle_weight * cycle
    gen_opt.zero_grad(set_to_none=True)
    generator.backward()
    gen_opt.step()

    seen_rgbd = histories[0].query(fake_rgbd.detach(), rng)
    seen_water = histories[1].query(fake_water.detach(), rng)
    judge = 0.5 * (lsgan(nets.judge_rgbd(rgbd), True) + lsgan(nets.judge_rgbd(seen_rgbd), False)
                   + lsgan(nets.judge_water(water), True) + lsgan(nets.judge_water(seen_water), False))
    disc_opt.zero_grad(set_to_none=True)
    judge.backward()
    disc_opt.step()
    terms = {"generator": generator, "cycle": cycle, "adversarial": adversarial, "discriminator": judge}
    return {k: float(v.detach()) for k, v in terms.items()}


def _fingerprint(run: UwnetRun, water: np.ndarray, rgb: np.ndarray, depth: np.ndarray) -> str:
    digest = hashlib.sha256(json.dumps(dataclasses.asdict(run), sort_keys=True).encode())
    for array in (water, rgb, depth):
        digest.update(np.ascontiguousarray(array).tobytes())
    here = Path(__file__)
    digest.update(codebase.code_fingerprint(codebase.import_closure(here) | {here}).encode())
    return digest.hexdigest()[:16]


def train_uwnet(run: UwnetRun, water: np.ndarray, rgb: np.ndarray, depth: np.ndarray, out_dir: Path,
                *, checkpoint_dir: Path, log: Callable[[int, dict], None] | None = None,
                on_start: Callable[[int], None] | None = None, progress: bool = True,
                device: torch.device = torch.device("cpu")) -> dict:
    """Train UW-Net on ``device`` on unpaired underwater frames water [N,H,W,3] uint8 and an RGB-D set
    (rgb [M,H,W,3] uint8, depth [M,H,W] metres). Writes out_dir/uwnet.pth (both generators) and
    out_dir/model.json; resumes from checkpoint_dir/state.pt written for the same run and data.
    Returns a summary (steps, resumed_from, seconds, frames/s, final loss terms)."""
    if len(water) == 0 or len(rgb) == 0:
        raise UwdepthError("UW-Net needs underwater frames and an RGB-D set; one of them is empty")
    torch.manual_seed(run.seed)
    nets = run.networks().to(device).train()
    generators = list(nets.to_rgbd.parameters()) + list(nets.to_water.parameters())
    judges = list(nets.judge_rgbd.parameters()) + list(nets.judge_water.parameters())
    # Adam as the authors' code (TensorFlow defaults beside the learning rate).
    optimizers = (torch.optim.Adam(generators, lr=run.lr), torch.optim.Adam(judges, lr=run.lr))
    histories = (ImageHistory(run.pool_size), ImageHistory(run.pool_size))
    checkpoint = Checkpoint(checkpoint_dir / STATE_FILE, _fingerprint(run, water, rgb, depth))

    def step_fn(step: int) -> dict:
        rng = np.random.default_rng([run.seed, step])
        w = rng.integers(0, len(water), run.batch_size)
        r = rng.integers(0, len(rgb), run.batch_size)  # drawn independently: unpaired
        flip = rng.random(2) < 0.5
        water_t = to_unit(water[w][:, :, ::-1] if flip[0] else water[w])
        rgbd_t = rgbd_batch(rgb[r][:, :, ::-1] if flip[1] else rgb[r], depth[r][:, :, ::-1] if flip[1] else depth[r],
                            run.max_depth)
        terms = training_step(nets, water_t.to(device), rgbd_t.to(device), run.cycle_weight, histories, rng=rng,
                              optimizers=optimizers)
        checkpoint.guard(step, all(math.isfinite(v) for v in terms.values()), "UW-Net loss", terms)
        return terms

    def snapshot() -> dict:
        return {"nets": nets.state_dict(), "optimizers": [o.state_dict() for o in optimizers],
                "histories": [h.images for h in histories]}

    def restore(state: dict) -> None:
        nets.load_state_dict(state["nets"])
        for opt, saved in zip(optimizers, state["optimizers"]):
            opt.load_state_dict(saved)
        for history, saved in zip(histories, state["histories"]):
            history.images = [image.to(device) for image in saved]

    schedule = Schedule(run.steps, run.checkpoint_every, run.log_every, run.batch_size, desc="uwnet")
    summary = resumable_loop(step_fn, schedule, checkpoint, snapshot, restore, log=log, on_start=on_start,
                             progress=progress)
    out_dir.mkdir(parents=True, exist_ok=True)
    nets.cpu()
    torch.save({"to_rgbd": nets.to_rgbd.state_dict(), "to_water": nets.to_water.state_dict()}, out_dir / WEIGHTS_FILE)
    (out_dir / "model.json").write_text(json.dumps({"kind": "uwnet", **dataclasses.asdict(run)}, indent=2))
    return summary


def load_uwnet(folder: Path):
    """The underwater -> RGB-D generator and the run it came from, from a train_uwnet output folder."""
    folder = Path(folder)
    try:
        info = json.loads((folder / "model.json").read_text())
        run = UwnetRun(**{k: v for k, v in info.items() if k != "kind"})
        weights = torch.load(folder / WEIGHTS_FILE, map_location="cpu", weights_only=True)
    except (OSError, json.JSONDecodeError, TypeError) as err:
        raise UwdepthError(f"{folder}: not a UW-Net model folder ({type(err).__name__})") from None
    nets = run.networks()
    nets.to_rgbd.load_state_dict(weights["to_rgbd"])
    return nets.to_rgbd.eval(), run


@torch.no_grad()
def predict_depth(to_rgbd: torch.nn.Module, frames: np.ndarray, max_depth: float, batch_size: int = 16,
                  device: torch.device = torch.device("cpu")) -> np.ndarray:
    """UW-Net's depth of uint8 frames [N,H,W,3], computed on ``device``: the generator's fourth channel
    in metres of the RGB-D set. Returns [N,H,W] (clamped above 0 so that 1/depth is defined)."""
    to_rgbd = to_rgbd.to(device)
    out = []
    for start in range(0, len(frames), batch_size):
        rgbd = to_rgbd(to_unit(np.asarray(frames[start:start + batch_size])).to(device))
        out.append(depth_from_channel(rgbd[:, 3], max_depth).clamp_min(1e-3 * max_depth).cpu().numpy())
    return np.concatenate(out)
