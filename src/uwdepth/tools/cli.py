"""The `uwdepth` command: predict, evaluate and export for a user's own dives."""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import cv2
import numpy as np
from tqdm import tqdm

from uwdepth.atomic import atomic_write_json, check_user_output, to_json, user_output
from uwdepth.data import layout
from uwdepth.errors import UwdepthError, run_cli
from uwdepth.evaluation import evaluate
from uwdepth.tools import predict
from uwdepth.visualize import colorize


def _frames(source: Path, every: int):
    """(name, RGB uint8) pairs from an image, a folder of images or a video."""
    from uwdepth.data.sources import iter_footage

    if source.is_file() and source.suffix.lower() in layout.IMAGE_EXTENSIONS:
        yield source.stem, layout.read_rgb(source)
        return
    yield from iter_footage(source, every, progress=False)


def cmd_predict(args) -> int:
    inputs = (args.input, *(v for v in (args.model, args.intrinsics, args.onnx, *(args.scale or ())[1:])
                            if v and Path(v).exists()))
    check_user_output(args.out, inputs)  # before any work: a refused --out costs nothing
    model = (predict.OnnxPredictor(predict.model_folder(args.model), args.onnx) if args.engine == "onnx"
             else predict.resolve_model(args.model))
    if isinstance(model, predict.PriorPredictor):
        raise UwdepthError("predict needs a trained network (--model <ablation> or a model folder), not a prior")
    ranges = predict.read_range_csv(Path(args.scale[1])) if args.scale and args.scale[0] == "range" else None
    # a refused or killed run leaves no half-written output folder, and never replaces the user's files
    with user_output(args.out, inputs, "predict") as out:
        count, started = _predict_into(out, args, model, ranges)
    print(f"predict: {count} frames to {args.out} ({count / (time.perf_counter() - started):.1f} frames/s)")
    return 0


def _predict_into(out: Path, args, model, ranges) -> tuple[int, float]:
    for sub in ("depth", "preview") + (("npy",) if args.npy else ()) + (("ply",) if args.pointcloud else ()):
        (out / sub).mkdir(parents=True, exist_ok=True)
    scales, previews, vmin, vmax = {}, [], None, None
    started, count = time.perf_counter(), 0
    bar = tqdm(_frames(Path(args.input), args.every), desc="predict", unit="frame")
    undistort = None
    for name, rgb in bar:
        K = predict.intrinsics_for_input(model.info, Path(args.intrinsics) if args.intrinsics else None,
                                         rgb.shape[1], rgb.shape[0])
        # Training warps distorted frames with a pinhole model, so only a camera the user names is undistorted.
        if args.intrinsics and K.dist:
            if undistort is None:
                undistort = (K.matrix(), np.asarray(K.dist))
            rgb = cv2.undistort(rgb, *undistort)
        pred = model(rgb)
        scale, source = _scale(args, name, pred.depth, ranges)
        depth = pred.depth * scale
        scales[name] = {"scale": scale, "source": source}
        cv2.imwrite(str(out / "depth" / f"{name}.png"), predict.depth_png_mm(depth))
        if args.npy:
            np.save(out / "npy" / f"{name}.npy", depth.astype(np.float32))
        if vmax is None:  # one colour scale for the whole run, from robust percentiles of its first frame
            vmin, vmax = (float(v) for v in np.percentile(depth, [2, 98]))
            vmax = vmax if vmax > vmin else vmin + 1e-6
        preview = colorize(depth, vmin, vmax, "magma_r")
        cv2.imwrite(str(out / "preview" / f"{name}.jpg"), preview[..., ::-1])
        if len(previews) < 12:
            previews.append((name, rgb, depth))
        if args.pointcloud and count % args.pointcloud_every == 0:
            if K is None:
                raise UwdepthError("--pointcloud needs intrinsics: pass --intrinsics or use a model trained here")
            keep = depth < args.max_range
            predict.write_ply(out / "ply" / f"{name}.ply", predict.backproject_points(depth, K.matrix(), keep),
                              rgb[keep])
        count += 1
        bar.set_postfix(fps=f"{count / (time.perf_counter() - started):.1f}")
    if count == 0:
        raise UwdepthError(f"{args.input}: no frames")
    atomic_write_json(out / "scale.json", {"mode": args.scale[0] if args.scale else "none", "frames": scales})
    _contact_sheet(previews, out / "contact_sheet.png")
    return count, started


def _scale(args, name: str, depth: np.ndarray, ranges) -> tuple[float, str]:
    if not args.scale:
        return 1.0, "none (network units)"
    mode = args.scale[0]
    if mode == "fixed":
        return _positive_float(args.scale[1]), "fixed"
    if mode == "range":
        row = predict.range_for_frame(ranges, name)
        if row is None:
            raise UwdepthError(f"{args.scale[1]}: no range for frame {name}")
        rng, u, v, radius = row
        return predict.scale_from_range(depth, rng, u, v, radius), f"range {rng} m at ({u}, {v})"
    gt_dir = Path(args.scale[1])
    candidates = [gt_dir / f"{name}{layout.DEPTH_SUFFIX}", gt_dir / f"{name}.tif", gt_dir / f"{name}.npy"]
    path = next((c for c in candidates if c.exists()), None)
    if path is None:
        raise UwdepthError(f"{gt_dir}: no ground truth for frame {name}")
    gt = np.load(path) if path.suffix == ".npy" else layout.read_depth(path)
    gt = cv2.resize(gt.astype(np.float32), (depth.shape[1], depth.shape[0]), interpolation=cv2.INTER_NEAREST)
    return predict.scale_from_ground_truth(depth, gt), f"median ground truth {path.name}"


def _contact_sheet(previews, path: Path, columns: int = 4) -> None:
    """A grid of the first frames, each above its depth, on one colour scale from the 2nd to the
    98th percentile of the depths shown (a scale from 0 would leave them all in its darkest part)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    values = np.concatenate([d[np.isfinite(d)].ravel() for _, _, d in previews])
    vmin, vmax = (float(v) for v in np.percentile(values, [2, 98]))
    vmax = vmax if vmax > vmin else vmin + 1e-6
    columns = min(columns, len(previews))
    rows = -(-len(previews) // columns)
    fig, axes = plt.subplots(2 * rows, columns, figsize=(2.6 * columns, 3.6 * rows), squeeze=False)
    for ax in axes.ravel():
        ax.set_axis_off()
    for k, (name, rgb, depth) in enumerate(previews):
        r, c = divmod(k, columns)
        axes[2 * r, c].imshow(rgb)
        axes[2 * r, c].set_title(name, fontsize=7)
        im = axes[2 * r + 1, c].imshow(depth, cmap="magma_r", vmin=vmin, vmax=vmax)
    fig.colorbar(im, ax=axes, shrink=0.7, label="depth (2nd-98th percentile)")
    fig.savefig(path, dpi=100, bbox_inches="tight")
    plt.close(fig)


def cmd_evaluate(args) -> int:
    """Evaluate a model on any dataset the readers understand, without retraining."""
    root = Path(args.data)
    if (root / layout.DATASET_FILE).exists():
        _, scenes = layout.load_dataset(root)
    else:
        from uwdepth.data.sources import _find_canyons_root

        base = _find_canyons_root(root) / "canyons"
        scenes = [layout.scan_scene(d.name, d / d.name, layout.FLSEA_CANYONS_INTRINSICS, require_depth=True)
                  for d in sorted(base.iterdir()) if (d / d.name / layout.IMAGE_DIR).is_dir()]
    scenes = [s for s in scenes if s.has_depth]
    if not scenes:
        raise UwdepthError(f"{root}: no scene with ground-truth depth to evaluate on")
    model = predict.resolve_model(args.model)
    ids = [f.id for s in scenes for f in s.frames][:: args.every]
    test = evaluate.load_test_frames(scenes, ids, args.bg_scenes or [])
    frames = {f.id: f for s in scenes for f in s.frames}
    depths, disps = [], []
    for frame in tqdm(test, desc="evaluate", unit="frame"):
        pred = model(layout.read_rgb(frames[frame.id].image))
        depths.append(pred.depth)
        disps.append(pred.disp)
    result = evaluate.evaluate_depths(test, depths, None if disps[0] is None else disps, args.min_depth,
                                      args.max_depth)
    background = evaluate.describe_background(result)
    with user_output(args.out, (args.data, *(m for m in (args.model,) if Path(m).exists())), "evaluate") as folder:
        (folder / "metrics.json").write_text(to_json({"model": args.model, "data": str(root), "background": background,
                                                      **evaluate.without_frames(result)}))
        (folder / "metrics.md").write_text(_metrics_markdown(result))
        evaluate.write_per_frame(folder / "per_frame.csv", {"model": result})
    o = result["overall"]
    print(f"evaluate: {result['frames']} frames, AbsRel {o['abs_rel']:.3f}, RMSE {o['rmse']:.3f}, "
          f"a1 {o['a1']:.3f}; {evaluate.background_line(o, background)} -> {args.out}")
    return 0


def _metrics_markdown(result: dict) -> str:
    keys = ["abs_rel", "sq_rel", "rmse", "rmse_log", "a1", "a2", "a3", "bg_error", "bg_ratio", "pearson"]
    lines = ["| scene | " + " | ".join(keys) + " |", "|" + "---|" * (len(keys) + 1)]
    for name, row in [*result["per_scene"].items(), ("overall", result["overall"])]:
        lines.append(f"| {name} | " + " | ".join(f"{row[k]:.4f}" if np.isfinite(row[k]) else "-" for k in keys) + " |")
    return "\n".join(lines) + "\n"


def cmd_export(args) -> int:
    from uwdepth.tools.export import export_model

    with user_output(args.out, tuple(m for m in (args.model,) if Path(m).exists()), "export") as folder:
        report = export_model(predict.model_folder(args.model), folder, args.height, args.width)
    print("export: " + ", ".join(f"{k}={v}" for k, v in report.items()))
    return 0


def cmd_sweep(args) -> int:
    from uwdepth.tools.sweep import run

    points = run(args.param, args.ablation, Path(args.out))
    print(f"sweep: {len(points)} experiments -> {args.out}/alpha_sweep.png, alpha_sweep.md")
    return 0


def _positive_float(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise UwdepthError(f"--scale fixed: {text!r} is not a number") from None
    if not np.isfinite(value) or value <= 0:
        raise UwdepthError(f"--scale fixed: the scale must be positive, got {text}")
    return value


def _positive_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a whole number") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be at least 1, got {value}")
    return value


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="uwdepth", description="Depth from underwater monocular footage.")
    sub = parser.add_subparsers(dest="command", required=True)

    p = sub.add_parser("predict", help="depth maps for an image, a folder of frames or a video")
    p.add_argument("input")
    p.add_argument("--model", default="full", help="an ablation of the pipeline (e.g. full) or a model folder")
    p.add_argument("--out", required=True)
    p.add_argument("--engine", choices=["torch", "onnx"], default="torch")
    p.add_argument("--onnx", type=Path, default=None, help="exported model for --engine onnx")
    p.add_argument("--intrinsics", help="camera YAML (width, height, fx, fy, cx, cy[, dist])")
    p.add_argument("--scale", nargs=2, metavar=("MODE", "VALUE"),
                   help="median-gt DIR | range CSV | fixed S (default: network units)")
    p.add_argument("--npy", action="store_true", help="also write float32 .npy depth")
    p.add_argument("--pointcloud", action="store_true", help="write a coloured PLY per frame")
    p.add_argument("--pointcloud-every", type=_positive_int, default=1)
    p.add_argument("--max-range", type=float, default=20.0, help="drop points beyond this depth (open water)")
    p.add_argument("--every", type=_positive_int, default=1, help="use every Nth frame")
    p.set_defaults(func=cmd_predict)

    e = sub.add_parser("evaluate", help="metrics of a model on an FLSea-layout or pipeline data folder")
    e.add_argument("--model", default="full", help="an ablation, a model folder, or a prior: ulap, mip, udcp")
    e.add_argument("--data", required=True)
    e.add_argument("--out", required=True)
    e.add_argument("--every", type=_positive_int, default=1)
    e.add_argument("--bg-scenes", nargs="*")
    e.add_argument("--min-depth", type=float, default=1e-3)
    e.add_argument("--max-depth", type=float, default=80.0)
    e.set_defaults(func=cmd_evaluate)

    x = sub.add_parser("export", help="TorchScript and ONNX export of a depth network")
    x.add_argument("--model", default="full")
    x.add_argument("--out", required=True)
    x.add_argument("--height", type=int, default=None)
    x.add_argument("--width", type=int, default=None)
    x.set_defaults(func=cmd_export)

    w = sub.add_parser("sweep", help="table and figure from finished `dvc exp` runs of a param sweep")
    w.add_argument("--param", default="ablations.full.loss.alpha")
    w.add_argument("--ablation", default="full")
    w.add_argument("--out", default="reports")
    w.set_defaults(func=cmd_sweep)
    return parser


SCALE_MODES = ("median-gt", "range", "fixed")


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    if getattr(args, "scale", None) and args.scale[0] not in SCALE_MODES:
        raise UwdepthError(f"--scale: mode must be one of {', '.join(SCALE_MODES)}, got {args.scale[0]!r}")
    if args.command == "predict" and args.engine == "onnx" and args.onnx is None:
        args.onnx = Path(args.model) / "depth.onnx" if Path(args.model).is_dir() else Path("exports") / "depth.onnx"
    return args.func(args)


def entry() -> None:
    sys.exit(run_cli(main))
