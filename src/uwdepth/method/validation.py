"""The validation pass and the choice of weights it allows.

Every checkpoint a run can score itself on the val split: the row's own self-supervised loss on
un-augmented frames, and, where the split has ground truth, Eigen's errors at the training size
(median-scaled, as the test protocol does). It is a monitor and the basis of ``train.keep: best``;
the test split is never seen. The pass runs the networks in eval mode without gradients and draws
no random numbers, so a run's weights are the same with it or without it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable

import numpy as np
import torch

# Eigen's errors logged per pass (the rest are in the evaluate stage's reports).
VAL_METRICS = ("abs_rel", "rmse", "a1")


@dataclass(frozen=True)
class ValSet:
    """What a validation pass reads, prepared once per run.

    batches: loss batches as the Batcher makes them, un-augmented; frames: [N,3,H,W] in [0,1];
    depth: [N,H,W] metres (0 = none) or None where the split has no ground truth. They stay in host
    memory (the whole split at 640x480 is gigabytes): each batch goes to ``device`` as it is scored."""

    batches: list[dict]
    frames: torch.Tensor
    depth: np.ndarray | None
    device: torch.device = torch.device("cpu")

    def batch(self, k: int) -> dict:
        # ordinary (unpinned) memory: pinning the whole split would lock gigabytes; a pass copies each once
        return {key: value.to(self.device) for key, value in self.batches[k].items()}


@torch.no_grad()
def validation_pass(depth_net: torch.nn.Module, pose_net: torch.nn.Module, val: ValSet,
                    batch_loss: Callable[[torch.nn.Module, torch.nn.Module, dict], torch.Tensor],
                    to_depth: Callable[[torch.Tensor], torch.Tensor],
                    *, metrics: Callable[[np.ndarray, np.ndarray], dict] | None, label_free: Callable | None = None,
                    chunk: int = 16) -> dict:
    """Score the networks on the val split; their train/eval modes are left as they were.

    batch_loss(depth_net, pose_net, batch) -> scalar loss of one batch; to_depth: sigmoid
    disparity [B,1,H,W] -> depth [B,1,H,W]; metrics(gt [H,W], pred [H,W]) -> Eigen's errors;
    label_free: like batch_loss, the error every model is scored by where there is no ground truth.
    Returns {"loss": mean over samples} where some val frame has both neighbours (and, with
    label_free, "label_free": its mean and "label_free_blocks": its mean per batch), plus
    VAL_METRICS averaged over frames with ground truth."""
    modes = depth_net.training, pose_net.training
    depth_net.eval()
    pose_net.eval()
    try:
        scores = {}
        if val.batches:
            sizes = [b["inputs"].shape[0] for b in val.batches]
            total = sum(float(batch_loss(depth_net, pose_net, val.batch(k))) * n for k, n in enumerate(sizes))
            scores["loss"] = total / sum(sizes)
            if label_free is not None and val.depth is None:
                blocks = [float(label_free(depth_net, pose_net, val.batch(k))) for k in range(len(sizes))]
                scores["label_free"] = float(np.dot(blocks, sizes) / sum(sizes))
                scores["label_free_blocks"] = blocks
        if val.depth is not None and metrics is not None:
            rows = []
            for start in range(0, len(val.frames), chunk):
                disp = depth_net(val.frames[start:start + chunk].to(val.device))[("disp", 0)].float()
                pred = to_depth(disp)[:, 0].cpu().numpy()
                rows += [metrics(gt, p) for gt, p in zip(val.depth[start:start + chunk], pred)]
            for key in VAL_METRICS:
                values = [r[key] for r in rows if math.isfinite(r[key])]
                scores[key] = float(np.mean(values)) if values else math.nan
    finally:
        depth_net.train(modes[0])
        pose_net.train(modes[1])
    return scores


class KeptWeights:
    """Which weights a run publishes. "last": the final ones. "best": those of the validation pass
    with the lowest AbsRel; where the val split has no ground truth, the lowest label-free error (the
    start, scored at step 0, is a candidate too), or else the lowest loss."""

    def __init__(self, rule: str) -> None:
        self.rule = rule
        self.step: int | None = None
        self.score = math.inf
        self.scores: dict = {}  # the kept pass's scores
        self.weights: dict | None = None

    @staticmethod
    def criterion(scores: dict) -> str:
        if math.isfinite(scores.get("abs_rel", math.nan)):
            return "abs_rel"
        return "label_free" if "label_free" in scores else "loss"

    def offer(self, step: int, scores: dict, depth_net: torch.nn.Module, pose_net: torch.nn.Module) -> None:
        """Consider the networks as they are after ``step``, scored by a validation pass."""
        if self.rule != "best":
            return
        score = scores.get(self.criterion(scores), math.nan)  # nan: nothing to choose by
        if math.isfinite(score) and score < self.score:
            self.step, self.score, self.scores = step, score, scores
            self.weights = {"depth": _copy(depth_net.state_dict()), "pose": _copy(pose_net.state_dict())}

    def state(self) -> dict:
        """What a checkpoint holds of the choice, so that a resumed run keeps choosing as before."""
        return {"kept": {"step": self.step, "score": self.score, "scores": self.scores, "weights": self.weights}}

    def restore(self, state: dict) -> None:
        kept = state.get("kept") or {}
        self.step, self.score, self.weights = kept.get("step"), kept.get("score", math.inf), kept.get("weights")
        self.scores = kept.get("scores") or {}

    def apply(self, depth_net: torch.nn.Module, pose_net: torch.nn.Module, last_step: int) -> dict:
        """Put the chosen weights into the networks; returns what was kept, for the run's summary."""
        if self.rule == "best" and self.weights is not None:
            depth_net.load_state_dict(self.weights["depth"])
            pose_net.load_state_dict(self.weights["pose"])
            return {"rule": "best", "step": self.step, "val_score": round(self.score, 6),
                    **({"label_free_blocks": self.scores["label_free_blocks"]} if "label_free_blocks" in self.scores
                       else {}),
                    **({"note": "the start: no trained weights scored better"} if self.step == 0 else {})}
        return {"rule": self.rule, "step": last_step,
                **({"note": "no validation pass scored the run; the last weights"} if self.rule == "best" else {})}


def _copy(state: dict) -> dict:
    return {k: v.detach().clone() for k, v in state.items()}
