"""Turn finished DVC experiments into a sweep table and figure (the paper's Fig. 4 for alpha)."""

from __future__ import annotations

import json
import subprocess
from pathlib import Path

from uwdepth.errors import UwdepthError


def _lookup(tree: dict, dotted: str):
    for part in dotted.split("."):
        if not isinstance(tree, dict) or part not in tree:
            return None
        tree = tree[part]
    return tree


def sweep_points(exp_show: list, param: str, ablation: str) -> list[dict]:
    """(param value, metrics of one ablation) per experiment in `dvc exp show --json` output."""
    points = []

    def visit(node):
        if isinstance(node, dict):
            data = node.get("data")
            if isinstance(data, dict) and "params" in data:
                params = (data.get("params") or {}).get("params.yaml", {}).get("data", {})
                metrics = data.get("metrics") or {}
                value = _lookup(params, param)
                row = (metrics.get(f"reports/metrics/rows/{ablation}.json") or {}).get("data")
                if value is not None and row:
                    points.append({"name": node.get("name") or node.get("rev", "")[:7], "value": value, **row})
            for child in node.values():
                visit(child)
        elif isinstance(node, list):
            for child in node:
                visit(child)

    visit(exp_show)
    unique = {(p["value"], p["abs_rel"]): p for p in points}  # the workspace repeats its baseline
    return sorted(unique.values(), key=lambda p: p["value"])


def write_sweep(points: list[dict], param: str, out: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import pandas as pd

    if not points:
        raise UwdepthError(f"no finished experiment sets {param}; run `dvc exp run --queue -S '{param}=...'` "
                           "and `dvc queue start` first")
    frame = pd.DataFrame(points)
    frame.to_csv(out / "alpha_sweep.csv", index=False, float_format="%.5g")
    fig, axes = plt.subplots(1, 4, figsize=(13, 3))
    for ax, key in zip(axes, ("abs_rel", "rmse", "bg_error", "bg_ratio")):
        ax.plot(frame["value"], frame[key], "o-")
        ax.set_xlabel(param.split(".")[-1])
        ax.set_title(key, fontsize=10)
    fig.tight_layout()
    fig.savefig(out / "alpha_sweep.png", dpi=110)  # matplotlib raises where it cannot write
    plt.close(fig)
    cols = ["value", "abs_rel", "rmse", "bg_error", "bg_ratio"]
    lines = ["| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    lines += ["| " + " | ".join(f"{r.get(c):.4g}" if isinstance(r.get(c), float) else str(r.get(c, "")) for c in cols)
              + " |" for r in points]
    (out / "alpha_sweep.md").write_text("\n".join(lines) + "\n")


def experiment_points(param: str, ablation: str) -> list[dict]:
    """One point per finished experiment that sets ``param``, from `dvc exp show --json`."""
    result = subprocess.run(["dvc", "exp", "show", "--json"], capture_output=True, text=True)
    if result.returncode:
        raise UwdepthError(f"dvc exp show failed: {result.stderr.strip().splitlines()[-1] if result.stderr else ''}")
    return sweep_points(json.loads(result.stdout), param, ablation)
