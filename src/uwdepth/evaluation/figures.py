"""The report's figures: what the stage shows beside the tables, built from the pipeline's outputs.

:func:`make_figures` reads the cache, the raw scenes and the evaluation outputs, and writes one
PNG per figure; each returns its caption. The plotting helpers below it draw arrays only.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402
import torch  # noqa: E402

from uwdepth.atomic import atomic_write_with  # noqa: E402
from uwdepth.config import HomomorphicConfig, LvwConfig, Params, lvw_kernel_at, resolution_scale  # noqa: E402
from uwdepth.data import augment, layout  # noqa: E402
from uwdepth.data.cache import Cache, SplitCache  # noqa: E402
from uwdepth.evaluation import frame_gap  # noqa: E402
from uwdepth.evaluation.evaluate import load_test_frames, resize_to  # noqa: E402
from uwdepth.evaluation.learning_curve import read_val_curves, smoothed  # noqa: E402
from uwdepth.method.losses import local_variation_weight  # noqa: E402
from uwdepth.stats import pearson  # noqa: E402


@dataclass(frozen=True)
class FigureSettings:
    """What the figures show, from the validated params.

    seed: the seed whose predictions and curves are shown; rows: the ablations' names;
    alpha, lvw: the shared loss's (for lvw.png); reference_width: the paper's frame width."""

    seed: int
    rows: tuple[str, ...]
    preview_frames: int
    max_frame_gap: int
    bg_scenes: tuple[str, ...]
    homomorphic: HomomorphicConfig
    alpha: float
    lvw: LvwConfig
    reference_width: int

    @classmethod
    def from_params(cls, params: Params) -> "FigureSettings":
        """The figures of a run of params: its first seed, its rows, the report's and the shared loss's settings."""
        return cls(seed=params.train.seeds[0], rows=tuple(params.ablations),
                   preview_frames=params.report.preview_frames,
                   max_frame_gap=params.report.max_frame_gap, bg_scenes=tuple(params.eval.bg_scenes),
                   homomorphic=params.augment.homomorphic, alpha=params.loss.alpha, lvw=params.loss.lvw,
                   reference_width=params.preprocess.reference_width)


@dataclass(frozen=True)
class _TestView:
    """The test frames the figures pick from: the cache split, the raw scenes and their ground truth."""

    split: SplitCache
    scenes: list
    frames: list
    picks: np.ndarray


def make_figures(settings: FigureSettings, evals: dict[str, dict], folder: Path, cache_root: Path = Path("data/cache"),
                 raw_root: Path = Path("data/raw"), *, eval_root: Path = Path("data/eval"),
                 curves_root: Path = Path("reports/train")) -> dict[str, str]:
    """Write every figure into folder; returns {figure name: caption}. evals: evaluated rows by name."""
    cache = Cache(cache_root, verify=False)
    _, scenes = layout.load_dataset(raw_root)
    test = cache.split("test")
    picks = np.linspace(0, len(test.ids) - 1, num=min(settings.preview_frames, len(test.ids))).astype(int)
    view = _TestView(test, scenes, load_test_frames(scenes, test.ids, list(settings.bg_scenes)), picks)
    captions = {"qualitative": _qualitative(view, settings.seed, evals, eval_root, folder),
                "background_masks": _background_masks(view, folder),
                "homomorphic": _homomorphic(view, cache.width, cache.height, settings, folder),
                "ulap_scatter": _ulap_scatter(view, cache.width, cache.height, folder)}
    captions.update(_frame_gap_and_lvw(scenes, settings, folder, (cache.height, cache.width)))
    curves = _training_curves(settings, curves_root, folder)
    if curves:
        captions["training_curves"] = curves
    return captions


def _qualitative(view: _TestView, seed: int, evals: dict, eval_root: Path, folder: Path) -> str:
    gts = [view.frames[i].gt for i in view.picks]
    rgbs = [np.asarray(view.split.frames[i]) for i in view.picks]
    methods = [m for m in ("baseline", "full", "uwnet") if m in evals and "mean" in evals[m]]
    preds = {}
    for m in methods:
        disp = np.load(Path(eval_root) / m / f"disp_s{0 if m == 'uwnet' else seed}.npy").astype(np.float32)
        preds[m] = [resize_to(1.0 / disp[i], gts[k].shape) for k, i in enumerate(view.picks)]
    figure_qualitative(rgbs, gts, preds, folder / "qualitative.png")
    return ("Test frames: input, ground truth (white = no ground truth: open water), and the median-scaled depth of "
            f"{', '.join(methods)} (seed {seed}), on one colour scale.")


def _background_masks(view: _TestView, folder: Path) -> str:
    panels = []
    for i in view.picks:
        frame = view.frames[i]
        overlay = np.asarray(view.split.frames[i]).copy()
        if frame.background is not None:
            bg = resize_to(frame.background.astype(np.float32), overlay.shape[:2]) > 0.5
            overlay[bg] = (0.5 * overlay[bg] + [0, 0, 127]).astype(np.uint8)
        panels.append((frame.id.split("/")[0], overlay, None))
    figure_panels(panels, folder / "background_masks.png")
    return ("Open-water pixels used by BGerror and bg_ratio (tinted blue): the background mask minus the dilated "
            "ground-truth region.")


def _homomorphic(view: _TestView, width: int, height: int, settings: FigureSettings, folder: Path) -> str:
    hom = settings.homomorphic
    low, high = augment.cutoff_span(hom.variant, tuple(hom.cutoff_range))
    rgb = np.asarray(view.split.frames[view.picks[0]])
    cutoffs = [0.0, *np.round(np.linspace(max(low, high / 8), high, 4), 3)]
    figure_panels([(f"F0 = {c:g}", augment.homomorphic_filter(rgb, c, hom.order, hom.variant), None)
                   for c in cutoffs], folder / "homomorphic.png")
    return (f"Homomorphic filtering ({hom.variant} variant) of a {width}x{height} training frame at cutoffs across "
            f"the range training draws from, F0 in [{low:g}, {high:g}] of each axis's Nyquist frequency (the paper's "
            f"250 of 320 bins at 640 wide is 0.78), the same share of the spectrum at any size. F0 = 0 is the original.")


def _ulap_scatter(view: _TestView, width: int, height: int, folder: Path) -> str:
    priors, depths = [], []
    for k in range(len(view.split.ids)):
        gt = resize_to(view.frames[k].gt, (height, width))
        valid = gt > 0
        priors.append(np.asarray(view.split.prior[k], np.float32)[valid])
        depths.append(gt[valid])
    prior, depth = np.concatenate(priors), np.concatenate(depths)
    figure_ulap_scatter(prior, depth, pearson(prior, depth), folder / "ulap_scatter.png")
    return "The ULAP cue against ground-truth depth on the test split (the paper: r = 0.46 on FLSea)."


def _frame_gap_and_lvw(scenes: list, settings: FigureSettings, folder: Path, size: tuple[int, int]) -> dict[str, str]:
    """frame_gap.png and lvw.png, on the first scene with an in-air twin and true poses (none: no figures).
    size: the training (height, width), at which lvw.png shows the window training uses."""
    scene = next((s for s in scenes if s.twin_root is not None and (s.root / "poses.txt").exists()), None)
    if scene is None:
        return {}
    gaps = frame_gap.frame_gap_errors(scene, settings.max_frame_gap)
    figure_frame_gap(gaps["gaps"], gaps["underwater"], gaps["in_air"], folder / "frame_gap.png")
    captions = {"frame_gap": (f"Photometric error of warping with the true depth and pose, {scene.name}, over pixels "
                              "that stay in view, mean of 8 frame pairs per gap. Measured (underwater vs in air): "
                              + ", ".join(f"gap {g}: {u:.3f} vs {a:.3f}" for g, u, a in
                                          zip(gaps["gaps"], gaps["underwater"], gaps["in_air"])) + ".")}
    frame = frame_gap.most_background_frame(scene)
    full_tgt, full_err, _ = frame_gap.true_geometry_reprojection(scene, frame, frame + 1, settings.alpha)
    tgt, err = resize_to(full_tgt, size), resize_to(full_err.astype(np.float32), size)
    lvw = settings.lvw
    kernel = lvw_kernel_at(lvw.kernel, resolution_scale(settings.reference_width, tgt.shape[1]))
    weight = _lvw_map(tgt, kernel, lvw.normalize)
    paper_size = (round(full_tgt.shape[0] * settings.reference_width / full_tgt.shape[1]), settings.reference_width)
    paper_weight = _lvw_map(resize_to(full_tgt, paper_size), lvw.kernel, lvw.normalize)
    paper_err = resize_to(full_err.astype(np.float32), paper_size)
    figure_panels([("scene", tgt, None), ("reprojection error", err, "magma"),
                   (f"LVW {kernel}x{kernel} (normalised)", weight, "gray"), ("weighted error", err * weight, "magma")],
                  folder / "lvw.png")
    captions["lvw"] = (f"LVW on a {tgt.shape[1]}x{tgt.shape[0]} frame: its reprojection error from the next frame with "
                       f"the true geometry, the normalised local variance over {kernel}x{kernel} windows (the paper's "
                       f"{lvw.kernel}x{lvw.kernel} at {settings.reference_width} px wide, scaled) and the weighted "
                       "error: open water is down-weighted. "
                       + lvw_shrinkage_text(weight, err, paper_weight, paper_err, kernel, paper_kernel=lvw.kernel,
                                            paper_size=paper_size))
    return captions


def _lvw_map(rgb: np.ndarray, kernel: int, normalize: str) -> np.ndarray:
    """LVW weights [H,W] of one float RGB frame [H,W,3] in [0,1]."""
    return local_variation_weight(torch.from_numpy(np.ascontiguousarray(rgb)).permute(2, 0, 1)[None].float(), kernel,
                                  normalize)[0, 0].numpy()


def lvw_shrinkage_text(weight: np.ndarray, err: np.ndarray, paper_weight: np.ndarray, paper_err: np.ndarray,
                       kernel: int, *, paper_kernel: int, paper_size: tuple[int, int]) -> str:
    """LVW measured on one frame at the training size and at the paper's: the mean weight and how many
    times smaller the weighted reprojection error is than the plain one (the factor by which
    smoothness's share of the loss grows, since smoothness is not weighted)."""
    def shrink(w, e):
        return float(e.mean() / max(float((w * e).mean()), 1e-12))

    return (f"Measured on this frame: mean weight {weight.mean():.3f} with the {kernel}x{kernel} window at "
            f"{weight.shape[1]}x{weight.shape[0]} (the reprojection term {shrink(weight, err):.1f}x smaller than "
            f"unweighted), {paper_weight.mean():.3f} with {paper_kernel}x{paper_kernel} at {paper_size[1]}x{paper_size[0]} "
            f"({shrink(paper_weight, paper_err):.1f}x).")


def smoothness_shares(tables: dict[str, pd.DataFrame]) -> dict[str, float]:
    """Smoothness's share of the loss, smoothness / (reprojection + smoothness), averaged over every
    logged step of a row's seeds. tables: :func:`curve_tables`' output. Returns row -> share."""
    if "smoothness" not in tables or "reprojection" not in tables:
        return {}
    both = tables["smoothness"].merge(tables["reprojection"], on=["step", "run"])
    both = both[~both["run"].str.startswith("pretrain/")]
    both["share"] = both["smoothness"] / (both["smoothness"] + both["reprojection"])
    return {row: float(group["share"].mean()) for row, group in both.groupby(both["run"].str.split("/").str[0])}


START_PHASES = ("in_air", "underwater")  # the pretrain stage's phases, each seed's in that order

# The curves reports/curves overlays: table name -> the DVCLive curve it gathers (its column is the
# curve's last name). The validation pass's AbsRel is logged only where the val split has ground truth.
CURVE_TERMS = {"loss": "loss", "reprojection": "reprojection", "smoothness": "smoothness",
               "val_abs_rel": "val/abs_rel", "val_loss": "val/loss"}


def curve_tables(rows: tuple[str, ...], seeds: tuple[int, ...], curves_root: Path = Path("reports/train"),
                 start_seeds: tuple[int, ...] | None = None) -> dict[str, pd.DataFrame]:
    """Every run's DVCLive curve of each term in CURVE_TERMS in one long table per term (step, run,
    value), so that `dvc plots show` overlays the rows and seeds in one plot per term; a term no
    run logged is an empty table. Runs: each start's phases ("pretrain/s0/in_air") and every row's seeds ("full/s0")."""
    runs = [*(f"pretrain/s{seed}/{phase}" for seed in (seeds if start_seeds is None else start_seeds)
              for phase in START_PHASES),
            *(f"{row}/s{seed}" for row in rows for seed in seeds)]
    tables = {}
    for name, curve in CURVE_TERMS.items():
        column, parts = curve.rsplit("/", 1)[-1], []
        for run in runs:
            tsv = Path(curves_root) / run / "plots" / "metrics" / f"{curve}.tsv"
            if tsv.exists():
                part = pd.read_csv(tsv, sep="\t")[["step", column]]
                parts.append(part.assign(run=run)[["step", "run", column]])
        # Header only when no run logged it (no val ground truth): the plot is empty, not missing.
        tables[name] = (pd.concat(parts, ignore_index=True) if parts
                        else pd.DataFrame({"step": [], "run": [], column: []}))
    return tables


def _training_curves(settings: FigureSettings, curves_root: Path, folder: Path) -> str | None:
    runs = {f"start {settings.seed} {phase.replace('_', ' ')}": f"pretrain/s{settings.seed}/{phase}" for phase in START_PHASES}
    runs = {**runs,
            **{name: f"{name}/s{settings.seed}" for name in settings.rows}}
    curves = {}
    for label, run in runs.items():
        tsv = Path(curves_root) / run / "plots" / "metrics" / "loss.tsv"
        if tsv.exists():
            curves[label] = pd.read_csv(tsv, sep="\t")
    if not curves:
        return None
    figure_training_curves(curves, folder / "training_curves.png")
    return (f"Total training loss against step: start {settings.seed}'s phases and every row (seed {settings.seed}); "
            "each starts its step count at 0.")


def learning_curve_figure(curves_root: Path, choice: dict, folder: Path) -> str:
    """learning_curve.png from the pilot's curves (reports/pilot/curves) and its choice; the caption."""
    curves = read_val_curves(curves_root, choice["seeds"])
    figure_learning_curve(curves, smoothed(curves.mean(axis=1)), choice["steps"], choice["plateau"],
                          folder / "learning_curve.png")
    return (f"The learning-curve pilot: the {choice.get('row', 'baseline')} row alone, seeds {choice['seeds']} from "
            "their own starts, "
            f"{choice['pilot_steps']} steps at a constant learning rate, val AbsRel every {choice['val_every']} steps. "
            f"Seed spread {choice['seed_spread']:.4f}; {choice['reason']}.")


# ---------------------------------------------------------------- plots
def save_figure(fig, path: Path) -> None:
    try:
        atomic_write_with(path, lambda tmp: fig.savefig(tmp, dpi=110, bbox_inches="tight", format="png"))
    finally:
        plt.close(fig)


def figure_qualitative(rgbs, gts, predictions: dict[str, list[np.ndarray]], path: Path) -> None:
    """Rows of test frames: input, ground truth, then each method's median-scaled depth, one colour scale."""
    vmax = float(np.percentile(np.concatenate([g[g > 0] for g in gts]), 98))
    cols = 2 + len(predictions)
    fig, axes = plt.subplots(len(rgbs), cols, figsize=(2.6 * cols, 1.8 * len(rgbs)), squeeze=False)
    for i, (rgb, gt) in enumerate(zip(rgbs, gts)):
        panels = [("input", rgb, None), ("ground truth", np.where(gt > 0, gt, np.nan), "depth")]
        for name, preds in predictions.items():
            pred = preds[i]
            scale = np.median(gt[gt > 0]) / np.median(pred[gt > 0]) if (gt > 0).any() else 1.0
            panels.append((name, pred * scale, "depth"))
        for ax, (title, img, kind) in zip(axes[i], panels):
            if kind is None:
                ax.imshow(img)
            else:
                im = ax.imshow(img, cmap="magma_r", vmin=0, vmax=vmax)
            ax.set_axis_off()
            if i == 0:
                ax.set_title(title, fontsize=9)
    fig.colorbar(im, ax=axes, shrink=0.6, label="depth (m, median-scaled)")
    save_figure(fig, path)


def figure_panels(panels: list[tuple[str, np.ndarray, str | None]], path: Path, ncols: int | None = None) -> None:
    """A row (or grid) of titled images; cmap None for RGB."""
    n = len(panels)
    ncols = ncols or n
    nrows = math.ceil(n / ncols)
    fig, axes = plt.subplots(nrows, ncols, figsize=(2.8 * ncols, 2.0 * nrows), squeeze=False)
    for ax in axes.ravel():
        ax.set_axis_off()
    for ax, (title, img, cmap) in zip(axes.ravel(), panels):
        ax.imshow(img, cmap=cmap)
        ax.set_title(title, fontsize=9)
    save_figure(fig, path)


def figure_ulap_scatter(prior: np.ndarray, depth: np.ndarray, r: float, path: Path) -> None:
    fig, ax = plt.subplots(figsize=(4.2, 3.4))
    hb = ax.hexbin(prior, depth, gridsize=50, bins="log", cmap="viridis", mincnt=1)
    fig.colorbar(hb, ax=ax, label="pixels (log)")
    ax.set_xlabel("ULAP cue u = max(B,G) - R")
    ax.set_ylabel("ground-truth depth (m)")
    ax.set_title(f"ULAP vs depth, Pearson r = {r:.2f}", fontsize=10)
    save_figure(fig, path)


def figure_frame_gap(gaps: list[int], underwater: list[float], in_air: list[float], path: Path) -> None:
    fig, ax = plt.subplots(figsize=(4.2, 3.2))
    ax.plot(gaps, underwater, "o-", label="underwater")
    ax.plot(gaps, in_air, "s-", label="in-air twin")
    ax.set_xlabel("frame gap")
    ax.set_ylabel("photometric reprojection error")
    ax.set_title("Reprojection error with true geometry", fontsize=10)
    ax.legend()
    save_figure(fig, path)


def figure_training_curves(curves: dict[str, pd.DataFrame], path: Path, column: str = "loss") -> None:
    fig, ax = plt.subplots(figsize=(6, 3.6))
    for name, df in curves.items():
        ax.plot(df["step"], df[column], label=name, lw=1.2)
    ax.set_xlabel("step")
    ax.set_ylabel(column)
    ax.set_yscale("log")
    ax.legend(fontsize=7, ncol=2)
    ax.set_title("Training loss of every ablation", fontsize=10)
    save_figure(fig, path)


def figure_learning_curve(curves: pd.DataFrame, mean: pd.Series, chosen: int, plateau: int | None,
                          path: Path) -> None:
    """The pilot's val AbsRel by step: each seed (curves' columns), their smoothed mean, the steps
    chosen and, where the curve flattened within the pilot, the plateau."""
    fig, ax = plt.subplots(figsize=(6, 3.6))
    for seed in curves.columns:
        ax.plot(curves.index, curves[seed], lw=0.8, alpha=0.6, label=f"seed {seed[1:]}")
    ax.plot(mean.index, mean, lw=2, color="k", label="mean, smoothed over 3 checkpoints")
    ax.axvline(chosen, color="tab:red", ls="--", lw=1.2, label=f"rows train {chosen} steps")
    if plateau is not None and plateau != chosen:
        ax.axvline(plateau, color="tab:grey", ls=":", lw=1.2, label=f"plateau at {plateau}")
    ax.set_xlabel("step")
    ax.set_ylabel("val AbsRel")
    ax.legend(fontsize=7)
    ax.set_title("Learning-curve pilot: the baseline alone at a constant learning rate", fontsize=10)
    save_figure(fig, path)
