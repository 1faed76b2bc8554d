"""Time the default training step of whichever uwdepth is importable (a child of the benchmark).

Run as a script with PYTHONPATH naming a source tree, so that the same harness times today's code
and an earlier commit's (``measure.bench_against_commit``). It uses only the API every version
since the one-schema refactor has: ``training_losses``, ``build_networks`` and the config classes.

    python step_probe.py THREADS STEPS [keep]  ->  one JSON line: median seconds per step, the loss

With ``keep`` the process first keeps the memory its tensors free (``uwdepth.memory``), as
training's loop does since that module exists; earlier commits' training did not. Where the tree
has network lanes (``uwdepth.method.lanes``) and THREADS >= 2, the step runs the two networks side
by side, and where its training converts the networks to channels_last (its train module says
``memory_format=torch.channels_last``), so does the probe: each as that tree's training runs.
"""

import sys

sys.path.pop(0)  # this folder's modules must not shadow installed ones, nor the tree under test

import contextlib  # noqa: E402
import inspect  # noqa: E402
import json  # noqa: E402
import time  # noqa: E402

import torch  # noqa: E402


def main(threads: int, steps: int, keep: bool = False) -> dict:
    if keep:
        from uwdepth.memory import keep_freed_memory

        keep_freed_memory()
    from uwdepth.config import CorrConfig, LossConfig, LvwConfig, ModelConfig
    from uwdepth.method import train as training
    from uwdepth.method.train import training_losses
    from uwdepth.models.build import build_networks

    torch.set_num_threads(threads)
    loss = LossConfig(automask=True, lvw=LvwConfig(enabled=True, kernel=3), corr=CorrConfig(enabled=True))
    model = ModelConfig()
    torch.manual_seed(0)
    nets = build_networks(model)
    channels_last = "memory_format=torch.channels_last" in inspect.getsource(training)
    if channels_last:
        nets.depth.to(memory_format=torch.channels_last)
        nets.pose.to(memory_format=torch.channels_last)
    g = torch.Generator().manual_seed(0)
    B, H, W = 8, 64, 96
    frames = torch.rand(B, 3, 3, H, W, generator=g)
    K = torch.eye(4).repeat(B, 1, 1)
    K[:, 0, 0] = K[:, 1, 1] = 1.2 * W
    K[:, 0, 2], K[:, 1, 2] = W / 2, H / 2
    batch = {"inputs": frames, "targets": frames, "prior": torch.rand(B, 1, H, W, generator=g), "K": K,
             "inv_K": torch.linalg.inv(K)}
    params = list(nets.depth.parameters()) + list(nets.pose.parameters())
    try:
        from uwdepth.method.lanes import lanes_for
    except ImportError:  # a tree from before the lanes
        lanes_for = None
    times, value = [], None
    with lanes_for(torch.device("cpu"), model) if lanes_for else contextlib.nullcontext() as lanes:
        extra = {} if lanes is None else {"lanes": lanes}
        for k in range(steps + 2):
            start = time.perf_counter()
            out = training_losses(nets.depth, nets.pose, batch, loss, model, frame_ids=(0, -1, 1),
                                  noise_generator=torch.Generator().manual_seed(1), **extra)
            out["loss"].backward() if lanes is None else lanes.backward(out["loss"])
            for p in params:
                p.grad = None
            if k >= 2:  # two warm-up steps
                times.append(time.perf_counter() - start)
            value = float(out["loss"].detach())
    times.sort()
    return {"seconds_per_step": times[len(times) // 2], "loss": value, "lanes": lanes is not None,
            "channels_last": channels_last}


if __name__ == "__main__":
    print(json.dumps(main(int(sys.argv[1]), int(sys.argv[2]), sys.argv[3:] == ["keep"])))
