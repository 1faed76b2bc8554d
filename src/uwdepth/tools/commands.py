"""What the `uwdepth` subcommands do: predict, evaluate, export and sweep (the parser is in cli.py,
which imports this module only once a command runs, so that `uwdepth --help` answers at once)."""

from __future__ import annotations

import contextlib
import time
from pathlib import Path

import cv2
import numpy as np
from tqdm import tqdm

from uwdepth.atomic import atomic_write_json, to_json
from uwdepth.data import layout
from uwdepth.errors import UwdepthError
from uwdepth.tools import predict
from uwdepth.tools.out_folder import check_user_output, user_output
from uwdepth.visualize import colorize


def _frames(source: Path, every: int):
    """(name, RGB uint8) pairs from an image, a folder of images or a video."""
    from uwdepth.data.sources import iter_footage

    if source.is_file() and source.suffix.lower() in layout.IMAGE_EXTENSIONS:
        yield source.stem, layout.read_rgb(source)
        return
    yield from iter_footage(source, every, progress=False)


def _device(choice: str) -> str:
    """--device: "auto" is CUDA where PyTorch sees one."""
    import torch

    if choice == "cuda" and not torch.cuda.is_available():
        raise UwdepthError("--device cuda: no CUDA device is available")
    return "cuda" if choice == "auto" and torch.cuda.is_available() else ("cpu" if choice == "auto" else choice)


def _onnx_path(args) -> Path:
    """--onnx, else <model folder>/depth.onnx, else exports/depth.onnx (a pipeline row's export)."""
    if args.onnx:
        return Path(args.onnx)
    return Path(args.model) / "depth.onnx" if Path(args.model).is_dir() else Path("exports") / "depth.onnx"


def _model_inputs(args) -> tuple[Path, ...]:
    """What --model reads (the folder a row name resolves to, and for --engine onnx the ONNX file):
    inputs, which no --out may hold."""
    found = [Path(args.model)] if Path(args.model).exists() else []
    if args.model not in predict.priors.PRIORS:
        with contextlib.suppress(UwdepthError):  # an unknown model is refused when it is loaded
            found.append(predict.model_folder(args.model, seed=args.seed))
    if getattr(args, "engine", "torch") == "onnx":
        found.append(_onnx_path(args))
    return tuple(p for p in found if p.exists())


def _load_model(args):
    """The predictor --model, --seed, --engine and --device name; says which model folder it is."""
    device = _device(args.device)
    if args.engine == "onnx":
        folder = predict.model_folder(args.model, seed=args.seed)
        model = predict.OnnxPredictor(folder, _onnx_path(args), device)
    else:
        model = predict.resolve_model(args.model, seed=args.seed, device=device)
    if isinstance(model, predict.TorchPredictor) and not Path(args.model).is_dir():
        print(f"model: {args.model}, {predict.model_folder(args.model, seed=args.seed)} on {device}")
    return model


def cmd_predict(args) -> int:
    inputs = (args.input, *_model_inputs(args),
              *(v for v in (args.intrinsics, *(args.scale or ())[1:]) if v and Path(v).exists()))
    check_user_output(args.out, inputs)  # before any work: a refused --out costs nothing
    layout.set_max_pixels(args.max_pixels)
    model = _load_model(args)
    if isinstance(model, predict.PriorPredictor):
        raise UwdepthError("predict needs a trained network (--model <ablation> or a model folder), not a prior")
    ranges = predict.read_range_csv(Path(args.scale[1])) if args.scale and args.scale[0] == "range" else None
    # a refused or killed run leaves no half-written output folder, and never replaces the user's files
    with user_output(args.out, inputs, "predict") as out:
        count, started = _predict_into(out, args, model, ranges)
    print(f"predict: {count} frames to {args.out} ({count / (time.perf_counter() - started):.1f} frames/s)")
    return 0


def _predict_into(out: Path, args, model, ranges) -> tuple[int, float]:
    """Predict every frame of args.input into out; returns (frames, start time)."""
    writer = _FrameWriter(out, args)
    scaler = predict.RangeScales(ranges, args.max_gap, args.scale[1]) if ranges is not None else None
    undistort = None
    for position, (name, rgb) in enumerate(tqdm(_frames(Path(args.input), args.every), desc="predict", unit="frame")):
        K = predict.intrinsics_for_input(model.info, Path(args.intrinsics) if args.intrinsics else None,
                                         rgb.shape[1], rgb.shape[0])
        # Training warps distorted frames with a pinhole model, so only a camera the user names is undistorted.
        if args.intrinsics and K.dist:
            if undistort is None:
                undistort = (K.matrix(), np.asarray(K.dist))
            rgb = cv2.undistort(rgb, *undistort)
        depth = model(rgb).depth
        if scaler is None:
            scale, source = _scale(args, name, depth)
            writer.write(predict.Scaled(name, (rgb, depth, K), scale, "measured" if args.scale else "none", source))
        else:
            for item in scaler.push(position, name, depth, (rgb, depth, K)):
                writer.write(item)
    for item in scaler.finish() if scaler is not None else ():
        writer.write(item)
    return writer.finish()


class _FrameWriter:
    """predict's outputs, frame by frame: depth PNG (millimetres), optional .npy and PLY, a preview
    on one colour scale, then scale.json and the contact sheet."""

    def __init__(self, out: Path, args) -> None:
        self.out, self.args = out, args
        for sub in ("depth", "preview") + (("npy",) if args.npy else ()) + (("ply",) if args.pointcloud else ()):
            (out / sub).mkdir(parents=True, exist_ok=True)
        self.scales, self.previews, self.colour_range = {}, [], None
        self.started, self.count = time.perf_counter(), 0

    def write(self, item: "predict.Scaled") -> None:
        rgb, depth, K = item.payload
        name, depth = item.name, depth * item.scale
        self.scales[name] = {"scale": item.scale, "how": item.how, "source": item.source}
        layout.write_image(self.out / "depth" / f"{name}.png", predict.depth_png_mm(depth))
        if self.args.npy:
            np.save(self.out / "npy" / f"{name}.npy", depth.astype(np.float32))
        if self.colour_range is None:  # one colour scale for the whole run, from robust percentiles of its first frame
            vmin, vmax = (float(v) for v in np.percentile(depth, [2, 98]))
            self.colour_range = (vmin, vmax if vmax > vmin else vmin + 1e-6)
        preview = colorize(depth, *self.colour_range, "magma_r")[..., ::-1]
        layout.write_image(self.out / "preview" / f"{name}.jpg", preview)
        if len(self.previews) < 12:
            self.previews.append((name, rgb, depth))
        if self.args.pointcloud and self.count % self.args.pointcloud_every == 0:
            if K is None:
                raise UwdepthError("--pointcloud needs intrinsics: pass --intrinsics or use a model trained here")
            keep = depth < self.args.max_range
            predict.write_ply(self.out / "ply" / f"{name}.ply", predict.backproject_points(depth, K.matrix(), keep),
                              rgb[keep])
        self.count += 1

    def finish(self) -> tuple[int, float]:
        if self.count == 0:
            raise UwdepthError(f"{self.args.input}: no frames")
        mode = self.args.scale[0] if self.args.scale else "none"
        atomic_write_json(self.out / "scale.json", {"mode": mode, "frames": self.scales})
        _contact_sheet(self.previews, self.out / "contact_sheet.png")
        return self.count, self.started


def _scale(args, name: str, depth: np.ndarray) -> tuple[float, str]:
    """The scale of one frame for --scale fixed or median-gt (range logs: predict.RangeScales)."""
    if not args.scale:
        return 1.0, "none (network units)"
    mode = args.scale[0]
    if mode == "fixed":
        return _positive_float(args.scale[1]), "fixed"
    gt_dir = Path(args.scale[1])
    candidates = [gt_dir / f"{name}{layout.DEPTH_SUFFIX}", gt_dir / f"{name}.tif", gt_dir / f"{name}.npy"]
    path = next((c for c in candidates if c.exists()), None)
    if path is None:
        raise UwdepthError(f"{gt_dir}: no ground truth for frame {name}")
    gt = layout.read_depth_array(path) if path.suffix == ".npy" else layout.read_depth(path)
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
    from uwdepth.evaluation import evaluate  # pandas: the `pipeline` extra; predict and export run without it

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
    model = predict.resolve_model(args.model, seed=args.seed, device=_device(args.device))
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
    with user_output(args.out, (args.data, *_model_inputs(args)), "evaluate") as folder:
        (folder / "metrics.json").write_text(to_json({"model": args.model, "data": str(root), "background": background,
                                                      **evaluate.without_frames(result)}))
        (folder / "metrics.md").write_text(_metrics_markdown(result))
        evaluate.write_per_frame(folder / "per_frame.csv", {"model": result})
    o = result["overall"]
    print(f"evaluate: {result['frames']} frames, AbsRel {o['abs_rel']:.3f}, RMSE {o['rmse']:.3f}, "
          f"a1 {o['a1']:.3f}; {evaluate.background_line(o, background)} -> {args.out}")
    return 0


def _metrics_markdown(result: dict) -> str:
    """metrics.md of `uwdepth evaluate`: one row per scene and the overall row."""
    keys = ["abs_rel", "sq_rel", "rmse", "rmse_log", "a1", "a2", "a3", "bg_error", "bg_ratio", "pearson"]
    lines = ["| scene | " + " | ".join(keys) + " |", "|" + "---|" * (len(keys) + 1)]
    for name, row in [*result["per_scene"].items(), ("overall", result["overall"])]:
        lines.append(f"| {name} | " + " | ".join(f"{row[k]:.4f}" if np.isfinite(row[k]) else "-" for k in keys) + " |")
    return "\n".join(lines) + "\n"


def cmd_export(args) -> int:
    from uwdepth.tools.export import export_model

    with user_output(args.out, _model_inputs(args), "export") as folder:
        report = export_model(predict.model_folder(args.model, seed=args.seed), folder, args.height, args.width)
    print("export: " + ", ".join(f"{k}={v}" for k, v in report.items()))
    return 0


def cmd_sweep(args) -> int:
    from uwdepth.tools.sweep import experiment_points, write_sweep

    check_user_output(args.out)  # before asking DVC: a refused --out costs nothing
    points = experiment_points(args.param, args.ablation)
    with user_output(args.out, (), "sweep") as folder:
        write_sweep(points, args.param, folder)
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


