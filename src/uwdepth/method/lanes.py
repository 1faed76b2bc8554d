"""The depth and the pose network side by side, each on its own share of the cores (CPU training).

Within a training step the two networks meet only in the loss: the depth network sees the target
frame, the pose network the frame pairs. On CPU the convolutions of one small batch use a second
core poorly (their small maps split into too little work per thread), so one process training one
run gets more from its cores by giving each network its own: forward and backward, the networks run
side by side on two threads, and the loss between them runs on all of the process's threads
(reports/bench.md, the lever ``lanes``).

:class:`NetworkLanes` does it. The loss is computed on detached copies of the networks' outputs;
its backward fills those copies' gradients, from which each lane runs its own network's backward.
The gradients are a single backward's, up to the rounding of another thread count per operation,
and do not depend on how the two threads interleave: every run with the same thread count gives
the same numbers.
"""

from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor, wait
from contextlib import contextmanager
from typing import Any, Callable, Iterator, TypeVar

import torch

from uwdepth.config import ModelConfig

__all__ = ["NetworkLanes", "lanes_for", "networks_take_alike", "forward_networks", "backward_networks"]

A = TypeVar("A")
B = TypeVar("B")


def _own_thread_count(threads: int) -> None:
    # A thread's first parallel op sets its count from the process-wide one; trigger that first,
    # so the count set here is the one this thread keeps.
    torch.get_num_threads()
    torch.set_num_threads(threads)


def _call(grad_enabled: bool, fn: Callable[[], A]) -> A:
    with torch.set_grad_enabled(grad_enabled):  # grad mode is per thread: take the caller's
        return fn()


def _detached(out: Any, roots: list, leaves: list) -> Any:
    """out with every tensor that requires grad replaced by a detached leaf that does; the
    originals go to roots, the leaves to leaves. out: a tensor, or a dict, list or tuple of them."""
    if isinstance(out, torch.Tensor):
        if not out.requires_grad:
            return out
        leaf = out.detach().requires_grad_()
        roots.append(out)
        leaves.append(leaf)
        return leaf
    if isinstance(out, dict):
        return {k: _detached(v, roots, leaves) for k, v in out.items()}
    if isinstance(out, tuple) and hasattr(out, "_fields"):  # a namedtuple takes its fields one by one
        return type(out)(*(_detached(v, roots, leaves) for v in out))
    if isinstance(out, (list, tuple)):
        return type(out)(_detached(v, roots, leaves) for v in out)
    return out


def _backward_from(roots: list[torch.Tensor], leaves: list[torch.Tensor]) -> None:
    """Backward through the graph of roots, with the gradients their detached copies received."""
    pairs = [(root, leaf.grad) for root, leaf in zip(roots, leaves) if leaf.grad is not None]
    if pairs:
        torch.autograd.backward([root for root, _ in pairs], [grad for _, grad in pairs])


class NetworkLanes:
    """Two long-lived threads, the first with ``threads - threads // 2`` intra-op threads, the
    second with ``threads // 2`` (``lane_threads``); the caller's own count stays as it was.

    ``run(first, second)`` calls both side by side and returns both results. ``forward`` and
    ``backward`` split one training step's graph at the networks' outputs (see the module). CPU
    only: autocast, which is per thread, is not carried into the lanes. Raises RuntimeError where
    threads cannot keep counts of their own (a parallel backend other than OpenMP).
    """

    def __init__(self, threads: int) -> None:
        if threads < 2:
            raise ValueError(f"two lanes need at least 2 threads, got {threads}")
        self.lane_threads = (threads - threads // 2, threads // 2)
        caller = torch.get_num_threads()
        self._pools: list[ThreadPoolExecutor] = []
        self._pending: tuple[tuple[list, list], tuple[list, list]] | None = None
        try:
            for k, n in enumerate(self.lane_threads):
                self._pools.append(ThreadPoolExecutor(1, thread_name_prefix=f"uwdepth-lane{k}",
                                                      initializer=_own_thread_count, initargs=(n,)))
                self._pools[-1].submit(int).result()  # start it now: its count also set the process-wide one
        except BaseException:
            self.close()
            raise
        finally:
            torch.set_num_threads(caller)
        if self.run(torch.get_num_threads, torch.get_num_threads) != self.lane_threads:
            self.close()
            raise RuntimeError("threads here do not keep intra-op counts of their own "
                               f"({torch.__config__.parallel_info().splitlines()[0]})")

    def run(self, first: Callable[[], A], second: Callable[[], B]) -> tuple[A, B]:
        """(first(), second()), each on its own lane, in the caller's grad mode. When either
        raises, both have finished and the first lane's error (else the second's) is raised."""
        grad = torch.is_grad_enabled()
        futures = [pool.submit(_call, grad, fn) for pool, fn in zip(self._pools, (first, second))]
        wait(futures)
        return futures[0].result(), futures[1].result()

    def forward(self, first: Callable[[], A], second: Callable[[], B]) -> tuple[A, B]:
        """Like :meth:`run`, with every output tensor that requires grad detached into a leaf that
        does; the loss is built on those, and :meth:`backward` carries its gradients on."""
        if self._pending is not None:
            # Its leaves' gradients would never reach the networks: refuse rather than train on half.
            raise RuntimeError("NetworkLanes.forward: the last forward was not carried back; call "
                               "backward(loss) (not loss.backward()) after each forward, or discard()")
        first_out, second_out = self.run(first, second)
        graphs = (([], []), ([], []))
        first_out = _detached(first_out, *graphs[0])
        second_out = _detached(second_out, *graphs[1])
        if graphs[0][0] or graphs[1][0]:  # nothing to carry back after a forward without gradients
            self._pending = graphs
        return first_out, second_out

    def backward(self, loss: torch.Tensor) -> None:
        """loss.backward() to the outputs of the last :meth:`forward`, then each lane's graph from
        there: every parameter of both networks gets its gradient, as from one backward."""
        if self._pending is None:
            raise RuntimeError("NetworkLanes.backward needs a forward first")
        graphs, self._pending = self._pending, None
        loss.backward()
        self.run(lambda: _backward_from(*graphs[0]), lambda: _backward_from(*graphs[1]))

    def discard(self) -> None:
        """Forget the last forward's graphs (a step abandoned before its backward)."""
        self._pending = None

    def close(self) -> None:
        """Stop both threads, after whatever they are running."""
        for pool in self._pools:
            pool.shutdown()

    def __enter__(self) -> "NetworkLanes":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def forward_networks(lanes: NetworkLanes | None, first: Callable[[], A], second: Callable[[], B]) -> tuple[A, B]:
    """(first(), second()): side by side through ``lanes.forward``, or one after the other without lanes."""
    return (first(), second()) if lanes is None else lanes.forward(first, second)


def backward_networks(lanes: NetworkLanes | None, loss: torch.Tensor) -> None:
    """A step's backward after :func:`forward_networks` with the same ``lanes``."""
    if lanes is None:
        loss.backward()
    else:
        lanes.backward(loss)


def networks_take_alike(model: ModelConfig) -> bool:
    """Whether the depth network takes about as long as the pose network, so that side by side
    neither lane waits long for the other: ResNet-18 with Monodepth2's decoder at the pose network's
    width (the pose network is a ResNet-18). HRNet-18 with DiffNet's decoder takes much longer than
    the pose network, so side by side its step gains nothing (reports/bench.md, the lanes' rows)."""
    return model.encoder == "resnet18" and model.decoder == "monodepth2" and model.width == model.pose_width


@contextmanager
def lanes_for(device: torch.device, model: ModelConfig, world: int = 1) -> Iterator[NetworkLanes | None]:
    """The lanes a training run uses: on CPU, with at least 2 intra-op threads, in a run of one
    process (under torchrun each network's gradient all-reduce would start from its own thread, in
    an order the ranks need not share), for networks that take alike (:func:`networks_take_alike`),
    where threads keep counts of their own. None otherwise, and the step runs both networks one
    after the other."""
    threads = torch.get_num_threads()
    if device.type != "cpu" or world > 1 or threads < 2 or not networks_take_alike(model):
        yield None
        return
    try:
        lanes = NetworkLanes(threads)
    except RuntimeError:  # no per-thread counts: the lanes would share the cores, not split them
        yield None
        return
    with lanes:
        yield lanes
