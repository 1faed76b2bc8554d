"""The resumable loop both trainers share: resume by fingerprint, periodic checkpoints, progress,
the non-finite guard and the run's summary. Each trainer supplies only its step and its state.

A trainer's step ``step_fn(step)`` does one optimisation step and returns its loss terms (scalar
tensors or floats); they are read back as floats only at logging steps, so the loop adds no
synchronisation to the others. ``snapshot()`` returns what a checkpoint must hold beyond the
step (weights, optimisers, ...) and ``restore(state)`` puts a matching checkpoint back.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

from uwdepth.errors import UwdepthError
from uwdepth.memory import keep_freed_memory
from uwdepth.models.checkpoint import load_state, save_state


@dataclass(frozen=True)
class Checkpoint:
    """Where a run's resumable state lives and what it was written for. Only the main process
    (rank 0 under torchrun) writes it."""

    path: Path
    fingerprint: str
    writes: bool = True

    def load(self) -> dict | None:
        """The saved state, or None when there is none or it was written for another run."""
        state = load_state(self.path)
        return state if state is not None and state.get("fingerprint") == self.fingerprint else None

    def save(self, step: int, terms: dict, payload: dict) -> None:
        if self.writes:
            save_state(self.path, {"step": step, "fingerprint": self.fingerprint, "terms": terms, **payload})

    def guard(self, step: int, finite: bool, what: str, terms: dict) -> None:
        """Stop the run with one line when a step produced a non-finite ``what``; the last good
        checkpoint stays where it is."""
        if finite:
            return
        saved = load_state(self.path)
        shown = ", ".join(f"{k}={float(getattr(v, 'detach', lambda: v)()):.4g}" for k, v in terms.items())
        raise UwdepthError(f"step {step}: non-finite {what} ({shown}); stopped, the last good checkpoint "
                           f"(step {saved['step'] if saved else 'none'}) is kept in {self.path}")


@dataclass(frozen=True)
class Schedule:
    """How long a run is and how often it logs and checkpoints; frames: images per step."""

    steps: int
    checkpoint_every: int
    log_every: int
    frames: int
    desc: str = "train"


def resumable_loop(step_fn: Callable[[int], dict], schedule: Schedule, checkpoint: Checkpoint,
                   snapshot: Callable[[], dict], restore: Callable[[dict], None],
                   *, log: Callable[[int, dict], None] | None = None, on_start: Callable[[int], None] | None = None,
                   progress: bool = True, validate: Callable[[int], dict] | None = None) -> dict:
    """Run step_fn from the checkpoint's step (or 0) to schedule.steps.

    log(step, terms + frames_per_s) every schedule.log_every steps and at the last; validate(step)
    at every checkpoint and the last step, before the checkpoint is written, its scores logged as
    "val/<name>"; on_start(step) once, with the step training starts from. Returns the summary:
    steps, resumed_from, seconds (validation included), mean frames/s of the training steps, the
    last logged terms ("final") and the last validation scores ("val"). The process keeps the
    memory its tensors free from then on (:func:`uwdepth.memory.keep_freed_memory`), since every
    step allocates the same again."""
    from tqdm import tqdm

    keep_freed_memory()
    start, terms, val = 0, {}, {}
    state = checkpoint.load()
    if state is not None:
        restore(state)
        start, terms, val = int(state["step"]), dict(state.get("terms", {})), dict(state.get("val", {}))
    if on_start is not None:
        on_start(start)
    window_start, window_frames, run_start, val_seconds = time.perf_counter(), 0, time.perf_counter(), 0.0
    bar = tqdm(range(start, schedule.steps), initial=start, total=schedule.steps, desc=schedule.desc, unit="step",
               mininterval=2, disable=not progress)
    for step in bar:
        out = step_fn(step)
        window_frames += schedule.frames
        done = step + 1
        logged = {}
        if done % schedule.log_every == 0 or done == schedule.steps:
            elapsed = time.perf_counter() - window_start
            fps = window_frames / elapsed if elapsed > 0 else float("nan")
            terms = {k: float(v) for k, v in out.items()}
            logged = {**terms, "frames_per_s": fps}
            bar.set_postfix(loss=f"{terms.get('loss', next(iter(terms.values()))):.4f}", fps=f"{fps:.1f}")
        at_checkpoint = done % schedule.checkpoint_every == 0 or done == schedule.steps
        if validate is not None and at_checkpoint:
            began = time.perf_counter()
            val = {k: [float(x) for x in v] if isinstance(v, list) else float(v) for k, v in validate(done).items()}
            val_seconds += time.perf_counter() - began
            logged.update({f"val/{k}": v for k, v in val.items() if not isinstance(v, list)})  # curves: scalars
        if logged:
            if log is not None:
                log(done, logged)
            if "frames_per_s" in logged:  # the next window starts after this step's logging and validation
                window_start, window_frames = time.perf_counter(), 0
        if done % schedule.checkpoint_every == 0 and done < schedule.steps:
            checkpoint.save(done, terms, {**snapshot(), "val": val})
    bar.close()
    seconds = time.perf_counter() - run_start
    if schedule.steps > start:
        checkpoint.save(schedule.steps, terms, {**snapshot(), "val": val})
    frames = (schedule.steps - start) * schedule.frames
    train_seconds = seconds - val_seconds
    mean_fps = frames / train_seconds if frames and train_seconds > 0 else float("nan")
    return {"steps": schedule.steps, "resumed_from": start, "seconds": round(seconds, 1),
            "validation_seconds": round(val_seconds, 1),
            "frames_per_s": round(mean_fps, 2) if math.isfinite(mean_fps) else None,
            "final": {k: round(v, 6) for k, v in terms.items()}, "val": rounded(val)}


def rounded(scores: dict) -> dict:
    """Scores to 6 decimals, lists of them (per-block scores) element by element."""
    return {k: [round(x, 6) for x in v] if isinstance(v, list) else round(v, 6) for k, v in scores.items()}
