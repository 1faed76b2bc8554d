"""The `uwdepth` command line: predict, evaluate and export for a user's own dives.

Only the parser lives here; torch, OpenCV and the rest load when a command runs
(:mod:`uwdepth.tools.commands`), so that `uwdepth --help` answers at once.
"""

from __future__ import annotations

import argparse
import sys

from uwdepth import __version__
from uwdepth.errors import UwdepthError, run_cli

SCALE_MODES = ("median-gt", "range", "fixed")
DEFAULT_MAX_PIXELS = 50_000_000  # the readers' own default (uwdepth.data.layout), kept in step by a test


class _Help(argparse.HelpFormatter):
    """Defaults shown beside every option that has one (and whose help does not say it already)."""

    def _get_help_string(self, action):
        text = action.help or ""
        if action.default not in (None, False, argparse.SUPPRESS) and "default" not in text:
            text += " (default: %(default)s)"
        return text


def _positive_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a whole number") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be at least 1, got {value}")
    return value


def _model_options(parser: argparse.ArgumentParser, priors: bool = False) -> None:
    what = "a row of the pipeline (e.g. full), a model folder" + (", or a prior: ulap, mip, udcp" if priors else "")
    parser.add_argument("--model", default="full", help=what)
    parser.add_argument("--seed", type=int, default=None,
                        help="which seed of a pipeline row (default: the first trained, named in the output)")
    parser.add_argument("--device", choices=["auto", "cpu", "cuda"], default="auto",
                        help="where the network runs (auto: CUDA when present)")


def _predict_parser(sub) -> None:
    p = sub.add_parser("predict", help="depth maps for an image, a folder of frames or a video", formatter_class=_Help)
    p.add_argument("input", help="an image, a folder of frames or a video file")
    _model_options(p)
    p.add_argument("--out", required=True, help="a new folder (or one an earlier uwdepth command wrote)")
    p.add_argument("--engine", choices=["torch", "onnx"], default="torch", help="PyTorch or ONNX Runtime")
    p.add_argument("--onnx", default=None, help="exported model for --engine onnx (default: <model folder>/depth.onnx, or "
                        "exports/depth.onnx for a pipeline row)")
    p.add_argument("--intrinsics", help="camera YAML (width, height, fx, fy, cx, cy[, dist]); default: the model's")
    p.add_argument("--scale", nargs=2, metavar=("MODE", "VALUE"),
                   help="metric scale: median-gt DIR | range CSV | fixed S (default: none, network units)")
    p.add_argument("--max-gap", type=_positive_int, default=10,
                   help="with --scale range: frames a scale may be interpolated across between logged ranges")
    p.add_argument("--npy", action="store_true", help="also write float32 .npy depth")
    p.add_argument("--pointcloud", action="store_true", help="write a coloured PLY per frame")
    p.add_argument("--pointcloud-every", type=_positive_int, default=1, help="a PLY for every Nth frame")
    p.add_argument("--max-range", type=float, default=20.0,
                   help="drop points farther than this from the PLYs (metres with --scale, else network units)")
    p.add_argument("--every", type=_positive_int, default=1, help="use every Nth frame")
    p.add_argument("--max-pixels", type=_positive_int, default=DEFAULT_MAX_PIXELS,
                   help="refuse images and video frames larger than this many pixels, before decoding")
    p.set_defaults(command_name="predict")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="uwdepth", description="Depth from underwater monocular footage.",
                                     formatter_class=_Help)
    parser.add_argument("--version", action="version", version=f"uwdepth {__version__}")
    sub = parser.add_subparsers(dest="command", required=True)
    _predict_parser(sub)

    e = sub.add_parser("evaluate", help="metrics of a model on an FLSea-layout or pipeline data folder",
                       formatter_class=_Help)
    _model_options(e, priors=True)
    e.add_argument("--data", required=True, help="an FLSea-layout folder (canyons/...) or a pipeline data/raw")
    e.add_argument("--out", required=True, help="a new folder (or one an earlier uwdepth command wrote)")
    e.add_argument("--every", type=_positive_int, default=1, help="use every Nth frame")
    e.add_argument("--bg-scenes", nargs="*", help="scenes whose background masks count (default: all that have one)")
    e.add_argument("--min-depth", type=float, default=1e-3, help="ground truth below this is ignored (metres)")
    e.add_argument("--max-depth", type=float, default=80.0, help="ground truth above this is ignored (metres)")
    e.set_defaults(command_name="evaluate")

    x = sub.add_parser("export", help="torch.export (.pt2) and ONNX export of a depth network", formatter_class=_Help)
    _model_options(x)
    x.add_argument("--out", required=True, help="a new folder (or one an earlier uwdepth command wrote)")
    x.add_argument("--height", type=int, default=None, help="input height (default: the training height)")
    x.add_argument("--width", type=int, default=None, help="input width (default: the training width)")
    x.set_defaults(command_name="export")

    w = sub.add_parser("sweep", help="table and figure from finished `dvc exp` runs of a param sweep",
                       formatter_class=_Help)
    w.add_argument("--param", default="ablations.full.loss.alpha", help="the swept param")
    w.add_argument("--ablation", default="full", help="the row whose metrics are plotted")
    w.add_argument("--out", default="sweeps",
                   help="a new folder (or one an earlier sweep wrote) for alpha_sweep.{png,md,csv}")
    w.set_defaults(command_name="sweep")
    return parser


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    if getattr(args, "scale", None) and args.scale[0] not in SCALE_MODES:
        raise UwdepthError(f"--scale: mode must be one of {', '.join(SCALE_MODES)}, got {args.scale[0]!r}")
    from uwdepth.tools import commands

    return getattr(commands, f"cmd_{args.command_name}")(args)


def entry() -> None:
    sys.exit(run_cli(main))
if __name__ == "__main__":
    entry()
