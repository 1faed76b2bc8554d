"""Batches built ahead of the step that uses them, so that a GPU does not wait on the CPU.

A training batch is built on the host (memmap reads, the homomorphic filter, colour jitter); on a
GPU that would leave the card idle while it happens. :class:`BatchPrefetcher` builds the next
steps' batches on a background thread in pinned memory and copies each to the device without
blocking. Each batch is a pure function of its step (``Batcher.batch``), so a batch built ahead is
the batch the step would have built itself: prefetching changes no number. On the CPU the step
already uses every core, so batches are built when asked, on the training thread.
"""

from __future__ import annotations

from concurrent.futures import Future, ThreadPoolExecutor
from typing import Callable

import torch


class BatchPrefetcher:
    """``get(step)``: step's batch on ``device``, from ``build(step)`` (a dict of CPU tensors).

    threaded: build ``ahead`` steps ahead on one background thread (default: on CUDA only). Use it
    as a context manager: leaving it stops the thread and drops what was built ahead.
    """

    def __init__(self, build: Callable[[int], dict], device: torch.device, ahead: int = 2,
                 threaded: bool | None = None) -> None:
        self.build, self.device, self.ahead = build, device, ahead
        self.threaded = device.type == "cuda" if threaded is None else threaded
        self._pool: ThreadPoolExecutor | None = None
        self._pending: dict[int, Future] = {}

    def __enter__(self) -> "BatchPrefetcher":
        if self.threaded:
            self._pool = ThreadPoolExecutor(1, thread_name_prefix="uwdepth-batches")
        return self

    def __exit__(self, *exc) -> None:
        if self._pool is not None:
            self._pool.shutdown(wait=True, cancel_futures=True)
            self._pool = None
        self._pending.clear()

    def _prepare(self, step: int) -> dict:
        batch = self.build(step)
        return {k: v.pin_memory() for k, v in batch.items()} if self.device.type == "cuda" else batch

    def _future(self, step: int) -> Future:
        if step not in self._pending:
            self._pending[step] = self._pool.submit(self._prepare, step)
        return self._pending[step]

    def get(self, step: int) -> dict:
        """Step's batch on the device; with a thread, the next ``ahead`` steps are queued meanwhile
        (a step asked out of order, as after a resume, drops the others built ahead)."""
        if self._pool is None:
            batch = self._prepare(step)
        else:
            future = self._future(step)
            for stale in [s for s in self._pending if not step <= s <= step + self.ahead]:
                self._pending.pop(stale).cancel()
            for later in range(step + 1, step + 1 + self.ahead):
                self._future(later)
            batch = future.result()
            del self._pending[step]
        return {k: v.to(self.device, non_blocking=True) for k, v in batch.items()}
