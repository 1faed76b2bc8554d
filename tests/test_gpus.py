"""Spreading runs over GPUs, on CPU: side-by-side workers on fake devices, a GPU of its own per
queued experiment, and one run over two gloo ranks launched by the stages through torchrun."""

import os
import subprocess
import sys
import time
import types
from pathlib import Path

import pytest
import torch
import yaml

from conftest import REPO, make_project, run_cmd
from uwdepth.config import HardwareConfig, ModelConfig, parse_params
from uwdepth.errors import ConfigError, UwdepthError, run_cli
from uwdepth.method.launch import torchrun_arguments
from uwdepth.method.runs import train_side_by_side
from uwdepth.models import checkpoint as ckpt
from uwdepth.models.build import build_networks


def record_where_it_ran(job: tuple) -> dict:
    """A worker's stand-in for a training run: note the seed, the process and the device it was shown
    (one file per call), wait until both workers have taken a run (a loaded machine may start the
    second one late), and die outright for the seed named to crash."""
    run, folder, crash = job
    if run.seed == crash:
        os._exit(3)  # as a run killed by the system: no exception, no result
    seen = os.environ.get("CUDA_VISIBLE_DEVICES")
    (Path(folder) / f"s{run.seed}-{os.getpid()}-{time.monotonic_ns()}").write_text(seen)
    deadline = time.monotonic() + 120
    while len({p.name.split("-")[1] for p in Path(folder).iterdir()}) < 2 and time.monotonic() < deadline:
        time.sleep(0.05)
    return {"seed": run.seed, "pid": os.getpid(), "gpu": seen}


def test_one_worker_per_gpu_each_seed_once_in_order(tmp_path):
    seeds = [0, 1, 2, 3, 4]
    jobs = [(types.SimpleNamespace(seed=s), tmp_path, None) for s in seeds]
    results = train_side_by_side(jobs, workers=2, threads=1, gpus=["3", "5"], job=record_where_it_ran)
    assert [r["seed"] for r in results] == seeds  # summaries in the seeds' order
    calls = sorted(p.name.split("-")[0] for p in tmp_path.iterdir())
    assert calls == [f"s{s}" for s in seeds]  # every seed ran exactly once
    device_of = {}
    for r in results:
        assert device_of.setdefault(r["pid"], r["gpu"]) == r["gpu"]  # a worker keeps its one device
    assert sorted(device_of.values()) == ["3", "5"]  # two workers, each shown only its own GPU


def test_a_worker_that_dies_fails_the_stage_in_one_line(tmp_path, capsys):
    jobs = [(types.SimpleNamespace(seed=s), tmp_path, 2) for s in (0, 1, 2, 3)]

    def stage(argv):
        train_side_by_side(jobs, workers=2, threads=1, gpus=["0", "1"], job=record_where_it_ran)

    assert run_cli(stage) == UwdepthError.exit_code
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("error: a training worker process died")
    assert "2" in err.split("seeds")[1].split("unfinished")[0] and "GPUs 0, 1" in err


def test_a_worker_that_cannot_start_says_why_in_one_line(tmp_path, capfd):
    """A worker whose set-up fails (here its thread count) is no kill: the stage says what failed,
    in one line, and no worker prints a traceback (the pool's own report of a failing initializer)."""
    jobs = [(types.SimpleNamespace(seed=s), tmp_path, None) for s in (0, 1)]

    def stage(argv):
        train_side_by_side(jobs, workers=2, threads=-1, job=record_where_it_ran)

    assert run_cli(stage) == UwdepthError.exit_code
    err = capfd.readouterr().err
    assert err.count("\n") == 1 and err.startswith("error: a training worker process could not start: ")
    assert "Traceback" not in err and not list(tmp_path.iterdir())  # no run began


CLAIM = """
import os, pathlib, sys, time
from uwdepth.errors import run_cli
from uwdepth.gpus import claim_gpu

def main(argv):
    gpu = claim_gpu(sys.argv[1], wait_s=float(sys.argv[2]))
    print(gpu, os.environ["CUDA_VISIBLE_DEVICES"], flush=True)
    while not pathlib.Path(sys.argv[3]).exists():
        time.sleep(0.05)

sys.exit(run_cli(main))
"""


def _claimer(locks: Path, release: Path, wait_s: float) -> subprocess.Popen:
    """A stage process of a queued experiment on a node of two (fake) GPUs: it claims one, says
    which, and holds it until `release` exists."""
    env = {**os.environ, "CUDA_VISIBLE_DEVICES": "0,1", "PYTHONPATH": str(REPO / "src")}
    return subprocess.Popen([sys.executable, "-c", CLAIM, str(locks), str(wait_s), str(release)], env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def test_queued_experiments_each_take_a_gpu_of_their_own(tmp_path):
    locks = tmp_path / "locks"
    first, second = _claimer(locks, tmp_path / "a", 0), _claimer(locks, tmp_path / "b", 0)
    taken = [first.stdout.readline().split(), second.stdout.readline().split()]
    assert sorted(gpu for gpu, _ in taken) == ["0", "1"]
    assert all(gpu == visible for gpu, visible in taken)  # each process sees only the GPU it holds
    third = _claimer(locks, tmp_path / "c", 0.5)  # both taken: it waits, then gives up in one line
    _, err = third.communicate(timeout=60)
    assert third.returncode == 1 and err.strip().splitlines()[-1].startswith("error: every GPU of 0, 1 stayed taken")
    (tmp_path / "a").touch()  # the first experiment's stage ends: its GPU is free again
    first.wait(timeout=60)
    fourth = _claimer(locks, tmp_path / "d", 30)
    assert fourth.stdout.readline().split()[0] == taken[0][0]
    (tmp_path / "b").touch()
    (tmp_path / "d").touch()
    for process in (second, fourth):
        process.wait(timeout=60)
        assert process.returncode == 0


def test_hardware_settings_are_checked_together():
    base = yaml.safe_load((REPO / "params.yaml").read_text())

    def with_hardware(**hardware):
        return parse_params({**base, "hardware": {**base["hardware"], **hardware}})

    assert with_hardware(nproc_per_node=4).hardware.ranks == 4
    for bad, named in (({"nproc_per_node": 3}, "train.batch_size = 8 must split evenly"),
                       ({"nnodes": 2}, "needs hardware.rdzv_endpoint"),
                       ({"nnodes": 2, "rdzv_endpoint": "node 1"}, "must be host:port"),
                       ({"nproc_per_node": 2, "gpu_locks": "/tmp/locks"}, "cannot also train with"),
                       ({"nproc_per_node": 0}, "hardware.nproc_per_node = 0 is out of range")):
        with pytest.raises(ConfigError, match=named):
            with_hardware(**bad)
    args = torchrun_arguments(HardwareConfig(nproc_per_node=4, nnodes=2, rdzv_endpoint="gpu01:29500"),
                              Path("stages/train.py"), ["--ablation", "full"], "train@full")
    assert args[args.index("--rdzv_endpoint") + 1] == "gpu01:29500" and args[args.index("--rdzv_id") + 1] == "train-full"
    assert args[-3:] == ["stages/train.py", "--ablation", "full"]


def _weights(folder: Path) -> torch.Tensor:
    """Every trained parameter of a published model folder, flattened into one (not the batch norms'
    running statistics: each rank's are of its own frames, and rank 0's are the ones kept)."""
    tensors = []
    for name in ckpt.WEIGHT_FILES:
        state = torch.load(folder / name, weights_only=True)
        tensors += [v.float().flatten() for k, v in state.items()
                    if isinstance(v, torch.Tensor) and v.is_floating_point() and "running_" not in k]
    return torch.cat(tensors)


# The tiny project's training split holds one target frame (a single scene of 7 frames: 3 train, 1 val,
# 3 test), so a global batch of 4 is that frame 4 times and each of two ranks has it twice: the same
# loss, batch norms included, as one process of 4 (no flip or jitter either, whose draws are per
# rank). The loss's per-pixel minimum over the sources turns rounding into other choices, so even one
# process of 2 copies trains apart from one of 4; that spread is the yardstick. Stated tolerance: the
# two-rank run's weight update (trained minus start) is no farther from the one-process run's than
# DDP_TOLERANCE times the batch-2 process's is. Each rank computes that batch-2 process's gradient,
# so the two-rank run matches it to float rounding (EXACT_TOLERANCE, relative).
DDP_TOLERANCE, EXACT_TOLERANCE = 2.0, 1e-5


@pytest.mark.slow
def test_dvc_repro_trains_one_run_over_two_ranks_as_one_process_does(tmp_path):
    work, params = make_project(tmp_path, {"data": {"synthetic": {"scenes": 1, "frames": 7}, "train_only_scenes": []},
                                           "train": {"batch_size": 4}, "augment": {"flip": False, "color_jitter": False},
                                           "hardware": {"nproc_per_node": 2}})
    params["ablations"] = {"baseline": params["ablations"]["baseline"]}
    (work / "params.yaml").write_text(yaml.safe_dump(params, sort_keys=False))
    env = {"OMP_NUM_THREADS": "1"}
    out = run_cmd(["dvc", "repro", "train@baseline"], work, env_extra=env)
    assert "pretrain: 1 start(s)" in out and "train@baseline: 1 run(s)" in out
    assert out.count("train@baseline: 1 run(s)") == 1  # rank 0 speaks, the other rank does not
    ranked = {name: _weights(work / "data" / "models" / name / "s0") for name in ("pretrain", "baseline")}
    summary = yaml.safe_load((work / "reports" / "train" / "baseline.json").read_text())
    assert summary["runs"]["s0"]["world_size"] == 2
    assert not list(work.rglob("*uwdepth-scratch*"))

    runs = {"ranked": ranked}
    for name, hardware, batch in (("single", 1, 4), ("half", 1, 2)):
        params["hardware"]["nproc_per_node"], params["train"]["batch_size"] = hardware, batch
        (work / "params.yaml").write_text(yaml.safe_dump(params, sort_keys=False))
        run_cmd(["dvc", "repro", "train@baseline"], work, env_extra=env)
        summary = yaml.safe_load((work / "reports" / "train" / "baseline.json").read_text())
        assert summary["runs"]["s0"]["world_size"] == 1 and summary["runs"]["s0"]["resumed_from"] == 0
        runs[name] = {stage: _weights(work / "data" / "models" / stage / "s0") for stage in ranked}
    torch.manual_seed(0)  # the start's own random initialisation (seed 0), saved as a model folder
    nets = build_networks(ModelConfig(**params["model"]))
    ckpt.save_weights(tmp_path / "random", nets.depth, nets.pose, {"height": 32, "width": 64})
    random = _weights(tmp_path / "random")

    def update(name: str, stage: str) -> torch.Tensor:
        start = random if stage == "pretrain" else runs[name]["pretrain"]
        return runs[name][stage] - start

    for stage in ranked:
        single = update("single", stage)
        apart, spread = ((update(other, stage) - single).norm() / single.norm() for other in ("ranked", "half"))
        assert 0 < apart <= DDP_TOLERANCE * spread, stage
        half = update("half", stage)
        assert (update("ranked", stage) - half).norm() <= EXACT_TOLERANCE * half.norm(), stage


def test_a_cpu_run_takes_gloo_even_where_cuda_is_there(monkeypatch):
    from uwdepth.method import train as training

    chosen, current = [], []
    monkeypatch.setenv("WORLD_SIZE", "2")
    monkeypatch.setenv("LOCAL_RANK", "1")
    monkeypatch.setattr(torch.cuda, "is_available", lambda: True)
    monkeypatch.setattr(torch.cuda, "set_device", lambda device: current.append(device))
    monkeypatch.setattr(training.dist, "is_initialized", lambda: False)
    monkeypatch.setattr(training.dist, "init_process_group",
                        lambda backend, timeout, device_id=None: chosen.append((backend, device_id, current[:])))
    monkeypatch.setattr(training.dist, "get_rank", lambda: 0)
    monkeypatch.setattr(training.dist, "get_world_size", lambda: 2)
    monkeypatch.setattr("atexit.register", lambda fn: None)
    devices = [training._distributed(torch.device(device))[0] for device in ("cpu", "cuda")]
    rank_gpu = torch.device("cuda", 1)
    # gloo for CPU tensors; NCCL bound to this rank's own GPU, made current before the group
    assert chosen == [("gloo", None, []), ("nccl", rank_gpu, [rank_gpu])] and devices == [torch.device("cpu"), rank_gpu]


def test_more_ranks_than_gpus_are_refused_before_launching(monkeypatch):
    from uwdepth.method import launch

    monkeypatch.setenv("CUDA_VISIBLE_DEVICES", "0")
    monkeypatch.delenv("WORLD_SIZE", raising=False)
    monkeypatch.setattr(launch, "launch_ranks", lambda *args: pytest.fail("launched"))
    with pytest.raises(ConfigError, match=r"nproc_per_node = 2 ranks need a GPU each, this node shows 1 \(0\)"):
        launch.hand_to_ranks(HardwareConfig(nproc_per_node=2), Path("stages/train.py"), [], "train@full", cuda=True)


def test_ranks_that_cannot_meet_fail_in_one_line(monkeypatch):
    from torch.distributed.elastic.rendezvous.api import RendezvousError
    from torch.distributed.launcher import api

    from uwdepth.method.launch import launch_ranks

    def never_meet(config, command):
        def run(*args):
            raise RendezvousError("The node 'gpu02' did not join the rendezvous\nmore detail")
        return run

    monkeypatch.setattr(api, "elastic_launch", never_meet)
    monkeypatch.setenv("OMP_NUM_THREADS", "1")  # launch_ranks sets it for its ranks where unset
    hardware = HardwareConfig(nproc_per_node=1, nnodes=2, rdzv_endpoint="gpu01:29500")
    with pytest.raises(UwdepthError) as err:
        launch_ranks(hardware, Path("stages/train.py"), [], "train@full", cores=2)
    assert str(err.value) == ("train@full: the ranks could not meet at gpu01:29500 (RendezvousError: The node "
                              "'gpu02' did not join the rendezvous); nothing was published")


# ---------------------------------------------------------------- CUDA-only paths, checked on CPU
STAGES = REPO / "stages"


def _load_stage(name: str):
    import importlib.util

    spec = importlib.util.spec_from_file_location(f"stage_{name}", STAGES / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.mark.parametrize("stage, argv", [("train", ["--ablation", "baseline"]), ("pretrain", [])])
def test_a_queued_experiment_asks_cuda_only_after_claiming_its_gpu(tmp_path, monkeypatch, stage, argv):
    """CUDA reads CUDA_VISIBLE_DEVICES once, when first asked: a stage that asks before claiming its
    GPU trains on device 0 whatever lock it holds. A fake CUDA records what it was shown when asked."""
    from uwdepth import gpus

    shown = []

    def is_available():
        shown.append(os.environ.get("CUDA_VISIBLE_DEVICES"))
        return False

    monkeypatch.setattr(torch.cuda, "is_available", is_available)
    monkeypatch.setenv("CUDA_VISIBLE_DEVICES", "0,1")
    monkeypatch.setenv("CUDA_DEVICE_ORDER", "PCI_BUS_ID")
    monkeypatch.setenv("CUBLAS_WORKSPACE_CONFIG", ":4096:8")
    locks = tmp_path / "locks"
    locks.mkdir()
    other = gpus.try_lock(gpus.lock_path(locks, "0"))  # another experiment trains on GPU 0
    params = yaml.safe_load((REPO / "params.yaml").read_text())
    params["hardware"]["gpu_locks"] = str(locks)
    params["train"]["device"] = "auto"
    (tmp_path / "params.yaml").write_text(yaml.safe_dump(params))
    monkeypatch.chdir(tmp_path)
    held = len(gpus._held)
    try:
        with pytest.raises((UwdepthError, OSError)):  # no data here: the stage stops once it reads the cache
            _load_stage(stage).main(argv)
    finally:
        os.close(other)
        for fd in gpus._held[held:]:
            os.close(fd)
        del gpus._held[held:]
    assert shown and set(shown) == {"1"}, shown


def test_precision_is_resolved_for_the_card_and_refused_where_it_cannot_run(monkeypatch):
    from uwdepth import device as devices

    cpu, gpu = torch.device("cpu"), torch.device("cuda", 0)
    assert devices.resolve_precision("auto", cpu) == "fp32"
    with pytest.raises(ConfigError, match="train.precision = fp16 is for CUDA GPUs"):
        devices.resolve_precision("fp16", cpu)
    monkeypatch.setattr(torch.cuda, "get_device_name", lambda device=None: "Tesla V100")
    for capability, auto in (((7, 0), "fp16"), ((8, 0), "bf16"), ((9, 0), "bf16")):
        monkeypatch.setattr(torch.cuda, "get_device_capability", lambda device=None, c=capability: c)
        assert devices.resolve_precision("auto", gpu) == auto
        assert devices.resolve_precision("fp32", gpu) == "fp32"
    monkeypatch.setattr(torch.cuda, "get_device_capability", lambda device=None: (7, 5))
    with pytest.raises(ConfigError, match="Tesla V100 has no bf16"):
        devices.resolve_precision("bf16", gpu)


def test_the_cpu_profile_trains_on_the_cpu_even_where_there_is_a_gpu():
    """hardware=cpu (the default) names the CPU: on a machine with a GPU, `make repro` does not take
    the GPU path silently while the params read the same."""
    cpu = yaml.safe_load((REPO / "conf" / "hardware" / "cpu.yaml").read_text())
    gpu = yaml.safe_load((REPO / "conf" / "hardware" / "gpu.yaml").read_text())
    params = yaml.safe_load((REPO / "params.yaml").read_text())
    assert cpu["train"]["device"] == params["train"]["device"] == "cpu" and gpu["train"]["device"] == "cuda"


def test_gpus_are_counted_without_nvidia_smi(tmp_path, monkeypatch):
    """A container without nvidia-smi still shows the driver's cards (/proc/driver/nvidia/gpus)."""
    from uwdepth import gpus

    monkeypatch.delenv("CUDA_VISIBLE_DEVICES", raising=False)
    monkeypatch.setattr(gpus.shutil, "which", lambda name: None)
    monkeypatch.setattr(gpus, "DRIVER_GPUS", tmp_path / "proc")
    monkeypatch.setattr(gpus, "DEVICE_NODES", tmp_path / "dev")
    (tmp_path / "dev").mkdir()
    assert gpus.visible_gpus() == []
    for bus in ("0000:41:00.0", "0000:01:00.0", "0000:81:00.0"):
        (tmp_path / "proc" / bus).mkdir(parents=True)
    assert gpus.visible_gpus() == ["0", "1", "2"]  # the host's cards
    for node in ("nvidia0", "nvidia1", "nvidiactl", "nvidia-uvm"):
        (tmp_path / "dev" / node).write_text("")
    assert gpus.visible_gpus() == ["0", "1"]  # the ones this container was given


def test_fp16_trains_with_a_gradient_scaler_and_resumes_with_it(tiny_cache, tmp_path, monkeypatch):
    """fp16 runs only on a GPU; here its path is taken on CPU (autocast to float16 exists there): the
    scaler scales (and skips the steps whose gradients overflow at its first scales, with their rate
    step), is checkpointed, and a resumed run ends where an uninterrupted one does."""
    from uwdepth.config import AugmentConfig, LossConfig
    from uwdepth.data.cache import Cache
    from uwdepth.method import train as training

    monkeypatch.setattr(training, "resolve_precision", lambda choice, device: "fp16")
    monkeypatch.setattr(training, "lanes_for", lambda *args: _no_lanes())
    run = training.RunConfig(model=ModelConfig(width=0.25, pose_width=0.25), loss=LossConfig(), augment=AugmentConfig(),
                             steps=4, batch_size=2, checkpoint_every=2, log_every=1, device="cpu")
    cache = Cache(tiny_cache / "cache")
    straight = training.train(run, cache, tmp_path / "a", tmp_path / "ck_a", progress=False)
    assert straight["precision"] == "fp16"
    assert "scaler" in ckpt.load_state(tmp_path / "ck_a" / ckpt.STATE_FILE)

    def crash(step, metrics, net):
        if step == 3:
            raise KeyboardInterrupt
    with pytest.raises(KeyboardInterrupt):
        training.train(run, cache, tmp_path / "b", tmp_path / "ck_b", log=crash, progress=False)
    resumed = training.train(run, cache, tmp_path / "b", tmp_path / "ck_b", progress=False)
    assert resumed["resumed_from"] == 2
    for name in ckpt.WEIGHT_FILES:
        a, b = (torch.load(folder / name, weights_only=True) for folder in (tmp_path / "a", tmp_path / "b"))
        assert all(torch.equal(a[k], b[k]) for k in a if isinstance(a[k], torch.Tensor)), name


def _no_lanes():
    import contextlib

    return contextlib.nullcontext(None)


def test_batches_built_ahead_are_the_batches_the_step_builds(tiny_cache):
    """The prefetching thread builds each step's batch as the step would, in any order of asking."""
    from uwdepth.config import AugmentConfig, HomomorphicConfig
    from uwdepth.data.cache import Cache
    from uwdepth.data.prefetch import BatchPrefetcher
    from uwdepth.method.train import Batcher

    cache = Cache(tiny_cache / "cache")
    batcher = Batcher(cache.split("train"), {i: cache.K(i) for i in range(len(cache.scenes))}, (0, -1, 1),
                      AugmentConfig(homomorphic=HomomorphicConfig(enabled=True)))

    def build(step):
        return batcher.batch(step, 2, 7)

    with BatchPrefetcher(build, torch.device("cpu"), ahead=2, threaded=True) as batches:
        for step in (0, 1, 2, 5, 6, 3):  # a jump, as a resume makes
            got, want = batches.get(step), build(step)
            assert got.keys() == want.keys() and all(torch.equal(got[k], want[k]) for k in want), step


def test_the_val_split_stays_in_host_memory(tiny_cache):
    """At 640x480 the val split is gigabytes: it stays on the host, each batch moved as it is scored."""
    from uwdepth.config import AugmentConfig, LossConfig
    from uwdepth.data.cache import Cache
    from uwdepth.method.train import RunConfig, val_set

    cache = Cache(tiny_cache / "cache")
    run = RunConfig(model=ModelConfig(), loss=LossConfig(), augment=AugmentConfig(), device="cpu")
    meta = torch.device("meta")  # a device nothing can be moved to before it is asked for
    val = val_set(cache.split("train"), {i: cache.K(i) for i in range(len(cache.scenes))}, run, meta)
    assert val.batches and val.frames.device.type == "cpu"
    assert all(v.device.type == "cpu" for b in val.batches for v in b.values())
    assert val.device == meta and val.batch(0)["inputs"].device == meta


def test_fp16_gradients_that_are_non_finite_at_every_scale_stop_the_run(tiny_cache, tmp_path, monkeypatch):
    """A gradient that is NaN whatever the loss scale (no overflow) makes the scaler skip every step
    and halve its scale: below one the run stops as a non-finite gradient does in fp32, instead of
    publishing untrained weights."""
    from uwdepth.config import AugmentConfig, LossConfig
    from uwdepth.data.cache import Cache
    from uwdepth.method import train as training

    monkeypatch.setattr(training, "resolve_precision", lambda choice, device: "fp16")
    monkeypatch.setattr(training, "lanes_for", lambda *args: _no_lanes())
    model = ModelConfig(width=0.25, pose_width=0.25)
    nets = build_networks(model)
    next(nets.depth.parameters()).register_hook(lambda grad: grad * float("nan"))
    run = training.RunConfig(model=model, loss=LossConfig(), augment=AugmentConfig(), steps=30, batch_size=2,
                             checkpoint_every=10, log_every=5, device="cpu")
    with pytest.raises(UwdepthError, match=r"non-finite gradients at every fp16 loss scale"):
        training.train(run, Cache(tiny_cache / "cache"), tmp_path / "m", tmp_path / "ck", progress=False,
                       networks=nets)
