"""Training runs as the pipeline's stages drive them: DVCLive curves, depth previews, outputs.

A run's curves are logged into its working folder (beside its checkpoint), so a run resumed
after a kill continues them from the checkpoint's step; the stage publishes them together
with the weights and the summary once every seed has finished. While it trains, each run's
curves are also mirrored, file by file and atomically, into a watch folder (reports/live/<stage>/
for the pipeline), so that ``dvc plots show`` on those files draws them as they grow.
"""

from __future__ import annotations

import csv
import io
import json
import multiprocessing
import os
import queue
import re
import shutil
from concurrent.futures import ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from pathlib import Path
from typing import Callable

import numpy as np
import torch

from uwdepth.atomic import atomic_write_text
from uwdepth.checksum import sha256_of
from uwdepth.config import HardwareConfig
from uwdepth.data.cache import Cache
from uwdepth.device import select_device
from uwdepth.errors import ConfigError, UwdepthError
from uwdepth.gpus import visible_gpus
from uwdepth.method.launch import launched_rank, launched_world, rank_outputs
from uwdepth.method.train import RunConfig, train
from uwdepth.models.checkpoint import start_folder
from uwdepth.visualize import preview_strip

PREVIEWS = 4  # depth previews logged per run
PREVIEW_NAME = re.compile(r"depth_step(\d+)\.png")


class TrainingLog:
    """train()'s on_start and log callbacks: every loss term, the lr and frames/s to DVCLive,
    and a few depth previews of one validation frame.

    folder: the run's DVCLive folder in its working area, continued when training resumes;
    watch: where its curves are mirrored after every log (None: nowhere).
    """

    def __init__(self, folder: Path, run: RunConfig, cache: Cache, watch: Path | None = None) -> None:
        self.folder = Path(folder)
        self.watch = None if watch is None else Path(watch)
        self.live = None
        split = cache.split("val" if cache.has("val") else "train")
        self.frame = np.array(split.frames[len(split.ids) // 2])  # a writable copy of the memory map
        # a multiple of log_every, since the log callback only sees those steps
        self.preview_every = -(-max(run.log_every, run.steps // PREVIEWS) // run.log_every) * run.log_every
        self.steps = run.steps

    def start(self, step: int) -> None:
        """Open the DVCLive folder at ``step``: empty for a fresh run, cut back to the checkpoint's
        step for a resumed one (rows a killed run logged after its last checkpoint are logged again)."""
        from dvclive import Live

        if step == 0:
            shutil.rmtree(self.folder, ignore_errors=True)
        else:
            truncate_curves(self.folder, step)
        self.live = Live(str(self.folder), dvcyaml=None, save_dvc_exp=False, resume=step > 0, report=None)
        if self.watch is not None:
            shutil.rmtree(self.watch, ignore_errors=True)
            self.mirror()

    def __call__(self, step: int, metrics: dict, depth_net) -> None:
        live = self.live
        live.step = step
        for name, value in metrics.items():
            live.log_metric(name, value)
        if step % self.preview_every == 0 or step == self.steps:
            live.log_image(f"depth_step{step:06d}.png", preview_strip(self.frame, preview_disparity(depth_net, self.frame)))
        live.next_step()
        self.mirror()

    def mirror(self) -> None:
        """Copy the curves (TSV files) to the watch folder, each replaced whole: a reader never sees
        half a file."""
        if self.watch is None:
            return
        metrics = self.folder / "plots" / "metrics"
        for tsv in metrics.rglob("*.tsv") if metrics.is_dir() else ():
            target = self.watch / tsv.relative_to(metrics)
            target.parent.mkdir(parents=True, exist_ok=True)
            atomic_write_text(target, tsv.read_text())

    def end(self) -> None:
        if self.live is None:
            return
        try:
            self.live.end()
        except FileNotFoundError as err:
            # DVCLive's last act is removing the editor's step signal, one file per repository
            # (.dvc/tmp/exps/run); a seed trained side by side may have removed it in between.
            if Path(err.filename or "").name != "DVCLIVE_STEP_COMPLETED":
                raise


@torch.no_grad()
def preview_disparity(depth_net, frame: np.ndarray) -> np.ndarray:
    """Sigmoid disparity [H,W] of one uint8 frame [H,W,3], leaving the network's mode as it was."""
    was_training = depth_net.training
    depth_net.eval()
    device = next(depth_net.parameters()).device
    x = torch.from_numpy(frame).permute(2, 0, 1)[None].float().div(255).to(device)
    disp = depth_net(x)[("disp", 0)][0, 0].float().cpu().numpy()
    depth_net.train(was_training)
    return disp


def truncate_curves(folder: Path, step: int) -> None:
    """Drop what a DVCLive folder holds beyond ``step``: later TSV rows and later previews."""
    for tsv in (folder / "plots" / "metrics").rglob("*.tsv") if folder.is_dir() else ():
        with open(tsv, newline="") as handle:
            rows = list(csv.reader(handle, delimiter="\t"))
        if not rows or "step" not in rows[0]:
            continue
        column = rows[0].index("step")
        kept = [rows[0]] + [r for r in rows[1:] if len(r) > column and int(float(r[column])) <= step]
        text = io.StringIO()
        csv.writer(text, delimiter="\t", lineterminator="\n").writerows(kept)  # DVCLive's own line ending
        atomic_write_text(tsv, text.getvalue())
    for image in (folder / "plots" / "images").glob("*.png") if folder.is_dir() else ():
        match = PREVIEW_NAME.fullmatch(image.name)
        if match and int(match.group(1)) > step:
            image.unlink()


def train_logged(run: RunConfig, cache: Cache, weights_dir: Path, work_dir: Path, curves_dir: Path,
                 *, init_from: Path | None, progress: bool = True, watch: Path | None = None,
                 val_metrics: Callable[[np.ndarray, np.ndarray], dict] | None = None) -> dict:
    """One run: train with checkpoints and curves in work_dir (mirrored to watch while it trains),
    then copy the curves to curves_dir. val_metrics: Eigen's errors for the validation pass."""
    log = TrainingLog(work_dir / "live", run, cache, watch)
    try:
        summary = train(run, cache, weights_dir, work_dir, init_from, log=log, on_start=log.start, progress=progress,
                        val_metrics=val_metrics)
    finally:
        log.end()
    if launched_rank() == 0:  # the other ranks log nothing
        shutil.copytree(work_dir / "live", curves_dir, dirs_exist_ok=True)
    return summary


def plan_workers(runs: int, workers: int | str = "auto", threads: int | None = None, cuda: bool = False,
                 cores: int | None = None, *, gpus: int | None = None, ranks: int = 1) -> tuple[int, int]:
    """(workers, threads per worker) for training `runs` runs. On GPUs at most one run per visible GPU
    (gpus: how many; default: visible_gpus()), "auto" as many as there are. On CPU, "auto" trains all
    runs at once with the cores shared out: small networks use one core each better than two cores
    one run (measured in reports/bench.md); a single run keeps every core. ranks > 1: this process
    is one of that many DDP ranks on the node, which train each run together, one run at a time."""
    cores = cores or len(os.sched_getaffinity(0)) or 1
    if ranks > 1:
        return 1, threads or max(1, cores // ranks)
    if cuda:
        most = max(1, min(runs, len(visible_gpus()) if gpus is None else gpus))
        workers = most if workers == "auto" else max(1, min(int(workers), most))
        return workers, threads or max(1, cores // workers)
    if workers == "auto":
        workers = runs if cores > 1 else 1
    workers = max(1, min(int(workers), runs))
    return workers, threads or max(1, cores // workers)


def worker_gpus(workers: int, cuda: bool) -> list[str] | None:
    """The GPU of each side-by-side worker, or None where the runs share this process's device (CPU,
    or one worker)."""
    return visible_gpus()[:workers] if cuda and workers > 1 else None


def plan_stage(runs: int, device: str, hardware: HardwareConfig, workers: int | str = "auto",
               threads: int | None = None) -> tuple[int, int, list[str] | None]:
    """A training stage's (workers, threads per worker, GPU per worker or None) for `runs` runs on
    train.device `device` (plan_workers, worker_gpus); a DDP rank trains the runs one at a time.
    With one worker, this process's torch threads are set here."""
    cuda = select_device(device).type == "cuda"
    ranks = hardware.nproc_per_node if launched_world() > 1 else 1
    workers, threads = plan_workers(runs, workers, threads, cuda=cuda, ranks=ranks)
    if workers == 1:
        torch.set_num_threads(threads)
    return workers, threads, worker_gpus(workers, cuda)


def _train_job(job: tuple) -> dict:
    """One run in a worker process (threads and GPU are set by the pool's initializer)."""
    run, cache_root, weights_dir, work_dir, curves_dir, init_from, progress, watch, val_metrics = job
    summary = train_logged(run, Cache(cache_root, verify=False), weights_dir, work_dir, curves_dir,
                           init_from=init_from, progress=progress, watch=watch, val_metrics=val_metrics)
    return {**summary, "gpu": _worker_gpu} if _worker_gpu is not None else summary


_worker_gpu: str | None = None  # the GPU a side-by-side worker process took for itself
_worker_unready: str | None = None  # why this worker could not set itself up, told by its first job


def _start_worker(threads: int, gpus) -> None:
    """A pool worker's first act: its thread count and, on GPUs, one GPU of its own from the queue
    of free ones (each worker takes one and keeps it for its life), before CUDA initialises.
    It never raises: a failing initializer breaks the pool with a traceback and a message that
    reads as a kill, so the reason waits for the worker's first job (_run_job)."""
    global _worker_gpu, _worker_unready
    try:
        torch.set_num_threads(threads)
        if gpus is not None:
            _worker_gpu = gpus.get(timeout=120)  # put before the pool starts; the hand-over may lag
            os.environ["CUDA_VISIBLE_DEVICES"] = _worker_gpu
    except queue.Empty:
        _worker_unready = "no free GPU was handed to it within 120 s"
    except Exception as exc:  # noqa: BLE001 - any reason is reported in one line by the job
        _worker_unready = f"{type(exc).__name__}: {exc}"


def _run_job(job: Callable[[tuple], dict], one: tuple) -> dict:
    """A pool worker's job, refused in one line where the worker could not set itself up."""
    if _worker_unready is not None:
        raise UwdepthError(f"a training worker process could not start: {_worker_unready}")
    return job(one)


def train_side_by_side(jobs: list[tuple], workers: int = 1, threads: int | None = None,
                       gpus: list[str] | None = None, job: Callable[[tuple], dict] = _train_job) -> list[dict]:
    """Run train_logged's argument tuples (see _train_job), `workers` at a time with `threads` each,
    on GPUs one worker per GPU of `gpus` (as many as workers; the next run starts on a GPU when its
    run ends); their summaries in order. The seed decides every draw, so where a run trains does
    not change what it computes. A worker process that dies (killed, or out of memory) fails all
    in one line naming the seeds it left unfinished. job: what a worker does with a tuple."""
    if workers == 1:
        return [job(one) for one in jobs]
    if gpus is not None and len(gpus) < workers:
        raise ValueError(f"{workers} workers need a GPU each, got {gpus}")
    context = multiprocessing.get_context("spawn")  # no forked copies of the parent's torch threads
    free = None
    if gpus is not None:
        free = context.Queue()
        for gpu in gpus[:workers]:
            free.put(gpu)
    with ProcessPoolExecutor(workers, mp_context=context, initializer=_start_worker,
                             initargs=(threads or 1, free)) as pool:
        futures = [pool.submit(_run_job, job, one) for one in jobs]
        try:
            return [future.result() for future in futures]
        except UwdepthError:
            # no new run starts beyond the one each worker has already taken, which finishes (the
            # pool cannot stop it) and keeps its checkpoints; then the stage fails
            pool.shutdown(cancel_futures=True)
            raise
        except BrokenProcessPool:
            unfinished = [one[0].seed for one, future in zip(jobs, futures) if future.exception() is not None]
            where = f" on GPUs {', '.join(gpus[:workers])}" if gpus is not None else ""
            raise UwdepthError(f"a training worker process died (killed, or out of memory) with seeds {unfinished} "
                               f"unfinished{where}; a re-run resumes every seed from its last checkpoint") from None


def train_ablation(name: str, runs: list[RunConfig], cache: Cache, models_dir: Path, checkpoints_dir: Path,
                   *, live_dir: Path, summary_path: Path, starts: dict[int, Path | None] | None = None,
                   extra: dict | None = None, workers: int = 1, threads: int | None = None,
                   watch_dir: Path | None = None,
                   val_metrics: Callable[[np.ndarray, np.ndarray], dict] | None = None,
                   gpus: list[str] | None = None) -> dict:
    """Train one ablation for every seed, `workers` runs at a time with `threads` each; seed s starts
    from starts[s] (missing or None: random weights). Publishes, all at once when every seed is done:
    weights to models_dir/s<seed>, curves to live_dir/s<seed>, the summary (plus ``extra``) to
    summary_path. While they train, the curves are mirrored to watch_dir/s<seed>, which is removed
    once the stage has published. gpus: one per worker (see train_side_by_side). Under torchrun
    every rank trains, and only rank 0 publishes."""
    starts = starts or {}
    main = launched_rank() == 0
    with rank_outputs() as out:
        models, curves = out.dir(models_dir), out.dir(live_dir)
        jobs = [(run, cache.root, models / f"s{run.seed}", checkpoints_dir / f"s{run.seed}", curves / f"s{run.seed}",
                 starts.get(run.seed), k == 0, None if watch_dir is None else Path(watch_dir) / f"s{run.seed}",
                 val_metrics)
                for k, run in enumerate(runs)]
        results = train_side_by_side(jobs, workers, threads, gpus)
        summary = {"ablation": name, **(extra or {}), "workers": workers, "threads_per_worker": threads,
                   "runs": {f"s{run.seed}": result for run, result in zip(runs, results)}}
        out.write_json(summary_path, summary)
    if watch_dir is not None and main:
        remove_watch(Path(watch_dir))
    return summary


def remove_watch(folder: Path) -> None:
    """Remove a stage's watch folder once it has published, and the folder above it once empty."""
    shutil.rmtree(folder, ignore_errors=True)
    try:
        folder.parent.rmdir()
    except OSError:
        pass  # another stage is still training, or it was never made


def pretrained_init(folder: Path, seed: int) -> Path | None:
    """The pretrain stage's start for seed, or None when it passed nothing on (random start, on
    purpose). A pretrain folder with weights but none for this seed is refused: the seed would
    otherwise train from random weights without a word."""
    info = Path(folder) / "INFO.json"
    if not info.exists() or not json.loads(info.read_text()).get("weights"):
        return None
    start = start_folder(folder, seed)
    if not start.is_dir():
        raise ConfigError(f"{folder}: no start for seed {seed} (it has {sorted(p.name for p in Path(folder).glob('s*'))}); "
                          "add the seed to pretrain.seeds and re-run the pretrain stage")
    return start


def row_starts(init_from: str | None, folder: Path, seeds: list[int]) -> dict[int, Path | None]:
    """Where each seed's run starts: the fixed start that train.init_from names, for every seed, or
    else the pretrain stage's start of that seed in folder (pretrained_init; None: random weights)."""
    if init_from:
        return dict.fromkeys(seeds, Path(init_from))
    return {seed: pretrained_init(folder, seed) for seed in seeds}


def describe_start(folder: Path, seed: int) -> dict:
    """Which start seed's run trained from, for its row's summary: the start's folder, what it was
    trained from (the pretrain folder's INFO.json) and the SHA-256 of each weight file, or a random
    initialisation."""
    start = pretrained_init(folder, seed)
    if start is None:
        return {"from": "random initialisation"}
    return {"folder": str(start), "from": json.loads((Path(folder) / "INFO.json").read_text()).get("from"),
            "sha256": {path.name: sha256_of(path) for path in sorted(start.glob("*.pth"))}}
