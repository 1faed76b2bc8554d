"""Typed, validated configuration: every knob of params.yaml, checked once at a stage's door.

Stages call :func:`load_params` and pass the typed pieces to the library; the
library never reads params.yaml. An unknown key, a wrong type or an out-of-range
value raises :class:`~uwdepth.errors.ConfigError` naming the key and what is allowed.
"""

from __future__ import annotations

import dataclasses
import math
import os
import re
import sys
import types
import typing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, ClassVar, Literal

from uwdepth.comparisons import RESERVED_NAMES
from uwdepth.comparisons import zero_shot as zero_shot_rows
from uwdepth.composition import hand_edit_warning, hand_edits
from uwdepth.errors import ConfigError
from uwdepth.textfiles import load_yaml


def _bounded(default, lo=None, hi=None, **extra):
    """A dataclass field with a validated range (inclusive) and optional extra rules."""
    return field(default=default, metadata={"min": lo, "max": hi, **extra})


def _listed(*values, **extra):
    return field(default_factory=lambda: list(values), metadata=extra)


# Ablation and scene names go into shell commands, stage names and file paths; a leading '-'
# would read as a command-line flag.
NAME_PATTERN = re.compile(r"[A-Za-z0-9_][A-Za-z0-9_-]*")
# A row's name also names its DVC stages (train@<row>) and their outputs: lower case, a letter first.
ROW_PATTERN = re.compile(r"[a-z][a-z0-9_]*")
# Names the pipeline's own outputs already use beside the ablations' (data/models/<name>, data/eval/<name>).
MAX_NAME_LENGTH = 64  # names become folder names and stage names


def _names(*values):
    """A list of names (scenes): each must match NAME_PATTERN."""
    return _listed(*values, names=True)


@dataclass(frozen=True)
class SyntheticConfig:
    """The embedded benchmark: rendered canyon scenes in FLSea's layout."""

    seed: int = 0
    scenes: int = _bounded(4, 1, 64)
    frames: int = _bounded(200, 3, 100_000)
    width: int = _bounded(192, 16, 4096)
    height: int = _bounded(120, 16, 4096)
    water: list[Literal["oceanic", "coastal", "green", "turbid"]] = _listed("coastal", "oceanic", "green", "turbid")
    speed: float = _bounded(0.25, 0.001, 2.0)
    vehicle_light_scenes: list[int] = _listed(2, min=0)


@dataclass(frozen=True)
class FlseaConfig:
    """Real FLSea-VI canyons: an extracted copy (root) or an archive (url + sha256)."""

    root: str | None = None
    url: str | None = None
    sha256: str | None = None
    scenes: list[str] = _names("flatiron", "horse_canyon", "tiny_canyon", "u_canyon")
    calibration: str | None = None
    every: int | Literal["auto"] = _bounded(1, 1, 10_000)  # frame step; auto: from measured motion


@dataclass(frozen=True)
class FolderConfig:
    """A user's own footage: a folder of frames or a video file, plus intrinsics."""

    path: str | None = None
    intrinsics: str | None = None
    every: int | Literal["auto"] = _bounded(1, 1, 10_000)  # frame gap (every frame kept); auto: from measured motion
    max_frames: int | None = _bounded(None, 3, 10_000_000)
    holdout: float = _bounded(0.1, 0.0, 0.5)  # the last share of frames, never trained on: the label-free check


@dataclass(frozen=True)
class DataConfig:
    source: Literal["synthetic", "flsea", "folder"] = "synthetic"
    val_frames: int = _bounded(10, 0, 1_000_000)
    motion_target_px: float = _bounded(3.0, 0.1, 100.0)  # every: auto aims at this median flow at training size
    max_pixels: int = _bounded(50_000_000, 1, 10_000_000_000)  # an image declaring more is refused before decoding
    train_only_scenes: list[str] = _names("canyon_1")
    embedded_twin: bool = False  # also render the benchmark's in-air twin, for the starts' in-air phase
    synthetic: SyntheticConfig = field(default_factory=SyntheticConfig)
    flsea: FlseaConfig = field(default_factory=FlseaConfig)
    folder: FolderConfig = field(default_factory=FolderConfig)


@dataclass(frozen=True)
class PreprocessConfig:
    """Training resolution; both must be multiples of 32 (five stride-2 stages).

    reference_width: the frame width the paper's pixel and frequency parameters refer to
    (its 640x480 input). The LVW window and the homomorphic cutoffs are converted from it to
    the training width; setting it to ``width`` uses them as written.
    """

    width: int = _bounded(96, 32, 4096, multiple=32)
    height: int = _bounded(64, 32, 4096, multiple=32)
    reference_width: int = _bounded(640, 16, 16384)


def resolution_scale(reference_width: int, width: int) -> float:
    """How much smaller (or larger) the training frames are than the paper's: width / reference_width."""
    return width / reference_width


def lvw_kernel_at(kernel: int, scale: float) -> int:
    """The LVW window covering the same share of the frame at another resolution: the odd
    number >= 3 nearest to kernel * scale (halves round up). 25 at 640 wide gives 3 at 96."""
    return max(3, 2 * math.floor((kernel * scale - 1) / 2 + 0.5) + 1)


@dataclass(frozen=True)
class ModelConfig:
    encoder: Literal["resnet18", "resnet34", "hrnet18"] = "resnet18"
    decoder: Literal["monodepth2", "diffnet"] = "monodepth2"
    width: float = _bounded(0.25, 0.05, 2.0)
    pose_width: float = _bounded(0.25, 0.05, 2.0)
    min_depth: float = _bounded(0.1, 1e-4, 1e4)
    max_depth: float = _bounded(100.0, 1e-3, 1e5)
    pretrained: str | None = None  # the depth encoder's ImageNet file (torchvision ResNet-18/34, HRNet-W18)
    pose_pretrained: str | None = None  # the pose encoder's (torchvision ResNet-18); default: pretrained's for resnet18


@dataclass(frozen=True)
class TrainConfig:
    steps: int = _bounded(1000, 1, 10_000_000)
    batch_size: int = _bounded(8, 1, 4096)
    lr: float = _bounded(2e-4, 1e-8, 1.0)
    lr_step: int = _bounded(1000, 1, 10_000_000)
    lr_gamma: float = _bounded(0.1, 0.0, 1.0)
    frame_ids: list[int] = _listed(0, -1, 1)
    seeds: list[int] = _listed(1000, 1001, 1002, min=0, max=2**32 - 1)  # what torch.manual_seed and numpy take
    checkpoint_every: int = _bounded(100, 1, 10_000_000)
    log_every: int = _bounded(20, 1, 10_000_000)
    device: Literal["auto", "cpu", "cuda"] = "cpu"  # auto: CUDA where torch sees a GPU
    # auto: bf16 autocast on a GPU that has it (Ampere and later), fp16 with a gradient scaler on an
    # older one, fp32 on the CPU; resolved at the stage's door and recorded in its summary
    precision: Literal["auto", "bf16", "fp16", "fp32"] = "auto"
    threads: int | None = _bounded(None, 1, 1024)
    workers: int | Literal["auto"] = _bounded("auto", 1, 64)  # a stage's runs (seeds) trained side by side
    init_from: str | None = "starts/inair"  # the fixed start (make start, committed); None: a start per seed
    validate: bool = True  # the val split's loss (and Eigen's errors where it has ground truth) every checkpoint
    keep: Literal["last", "best"] = "last"  # which weights a row publishes: the last, or the best on val


@dataclass(frozen=True)
class PretrainConfig:
    """The starts the rows train from: Monodepth2's recipe in air on the twin scenes (the embedded
    analogue of KITTI weights; steps), then underwater on the training frames (underwater_steps;
    0 skips it). Each phase steps its learning rate down by train.lr_gamma at its lr_step. With
    train.init_from (the benchmark's default, the committed fixed start), that start is copied for
    every seed instead; without, one start per seed, trained with that seed: seed s of every row
    starts from start s, so an interval over seeds covers a rerun of the whole pipeline, start
    included."""

    enabled: bool = True
    seeds: list[int] = _listed(1000, 1001, 1002, min=0, max=2**32 - 1)
    checkpoint_every: int = _bounded(100, 1, 10_000_000)
    steps: int = _bounded(800, 1, 10_000_000)
    lr_step: int = _bounded(600, 1, 10_000_000)
    frame_ids: list[int] = _listed(0, -2, 2)  # the in-air phase's frame offsets (val's choice); underwater: train's
    smoothness: float = _bounded(1e-3, 0.0, 1e3)  # the starts' disparity smoothness: Monodepth2's
    underwater_steps: int = _bounded(0, 0, 10_000_000)
    underwater_lr_step: int = _bounded(1, 1, 10_000_000)


@dataclass(frozen=True)
class PilotConfig:
    """The learning-curve pilot (`make pilot`) that fixes the rows' steps before any verdict is read:
    one row alone, from starts pretrain.seeds, at a constant learning rate, validated every val_every
    steps; max_steps is the most steps per row that fit the time budget."""

    row: str = "baseline"
    seeds: list[int] = _listed(200, 201, 202, min=0, max=2**32 - 1)
    steps: int = _bounded(2400, 1, 10_000_000)
    val_every: int = _bounded(100, 1, 10_000_000)
    max_steps: int = _bounded(1400, 1, 10_000_000)
    train_minutes: float = _bounded(45.0, 0.1, 1e6)  # what training every row may take on the pilot's machine


@dataclass(frozen=True)
class LvwConfig:
    TABLE_COLUMN: ClassVar[str] = "LVW"  # Table I's switch column (uwdepth.evaluation.report)

    enabled: bool = False
    kernel: int = _bounded(25, 3, 255, odd=True)
    normalize: Literal["image", "batch"] = "image"
    weight_identity: bool = True
    mean_one: bool = False  # a control: each image's weights rescaled to mean 1 (the pattern, not the shrinkage)

    def table_cell(self) -> str:
        return ("x, mean 1" if self.mean_one else "x") if self.enabled else ""


@dataclass(frozen=True)
class CorrConfig:
    TABLE_COLUMN: ClassVar[str] = "L_corr"

    enabled: bool = False
    weight: float = _bounded(1e-5, 0.0, 1e3)
    reduce: Literal["image", "batch"] = "image"

    def table_cell(self) -> str:
        return "x" if self.enabled else ""


@dataclass(frozen=True)
class LossConfig:
    alpha: float = _bounded(0.1, 0.0, 1.0)
    smoothness: float = _bounded(1e-4, 0.0, 1e3)  # the rows'; chosen on val (reports/choices.md)
    automask: bool = False
    lvw: LvwConfig = field(default_factory=LvwConfig)
    corr: CorrConfig = field(default_factory=CorrConfig)


def loss_at_resolution(loss: LossConfig, scale: float) -> LossConfig:
    """The loss with its pixel parameters (the LVW window) converted from the reference width to the
    training width (scale = width / reference_width). Applied once, where a run is assembled."""
    return dataclasses.replace(loss, lvw=dataclasses.replace(loss.lvw, kernel=lvw_kernel_at(loss.lvw.kernel, scale)))


@dataclass(frozen=True)
class HomomorphicConfig:
    TABLE_COLUMN: ClassVar[str] = "Aug"

    enabled: bool = False
    variant: Literal["paper", "authors"] = "paper"
    cutoff_range: list[float] = _listed(0.0, 0.78125)  # fractions of Nyquist: the paper's 250 of 320 bins
    order: int = _bounded(2, 1, 16)
    p: float = _bounded(1.0, 0.0, 1.0)
    apply_to: Literal["input", "input_and_target"] = "input"
    # filtered copies of every training frame that preprocess caches: only apply_to input_and_target
    # (the authors' variant) reads them; the paper's filters each batch as it is built
    variants: int = _bounded(4, 0, 64)

    def table_cell(self) -> str:
        return "x" if self.enabled else ""


@dataclass(frozen=True)
class AugmentConfig:
    color_jitter: bool = True
    flip: bool = True
    homomorphic: HomomorphicConfig = field(default_factory=HomomorphicConfig)


@dataclass(frozen=True)
class AblationRow:
    """One trained row of the paper's Table I: partial mappings of the ``loss`` and ``augment``
    sections, merged over the shared ones by :func:`merge_override` (any key, at any depth)."""

    loss: dict[str, Any] | None = None
    augment: dict[str, Any] | None = None


@dataclass(frozen=True)
class RgbdConfig:
    """UW-Net's unpaired terrestrial RGB-D set: a folder with rgb/ and depth/ (an NYU-style export),
    or null for the embedded benchmark's in-air twin of data.train_only_scenes."""

    path: str | None = None
    depth_scale: float = _bounded(1.0, 1e-9, 1e9)  # metres per stored depth unit (0.001: millimetre PNGs)


@dataclass(frozen=True)
class UwnetConfig:
    """The UW-Net row of Table I: domain transfer trained by the pipeline (off by default)."""

    enabled: bool = False
    steps: int = _bounded(600, 1, 10_000_000)
    batch_size: int = _bounded(4, 1, 4096)
    lr: float = _bounded(1e-4, 1e-8, 1.0)
    cycle_weight: float = _bounded(5.0, 0.0, 1e4)
    max_depth: float = _bounded(15.0, 1e-3, 1e5)  # the RGB-D depth the fourth channel's +1 stands for
    pool_size: int = _bounded(50, 0, 10_000)
    blocks: int = _bounded(5, 1, 8)
    growth: int = _bounded(12, 1, 256)
    head: int = _bounded(32, 4, 1024)
    checkpoint_every: int = _bounded(200, 1, 10_000_000)
    rgbd: RgbdConfig = field(default_factory=RgbdConfig)


@dataclass(frozen=True)
class EvalConfig:
    test_frames: int = _bounded(30, 1, 1_000_000)
    min_depth: float = _bounded(1e-3, 0.0, 1e4)
    max_depth: float = _bounded(80.0, 1e-3, 1e5)
    bg_scenes: list[str] = _names()
    batch_size: int = _bounded(16, 1, 4096)
    # A zero-shot comparison row's weights folder by its name (uwdepth.comparisons); null skips the row.
    zero_shot: dict[str, str | None] = field(default_factory=lambda: {c.name: None for c in zero_shot_rows()})


@dataclass(frozen=True)
class ReportConfig:
    preview_frames: int = _bounded(4, 1, 64)
    max_frame_gap: int = _bounded(6, 1, 100)


@dataclass(frozen=True)
class HardwareConfig:
    """How the training stages spread over GPUs beyond train.device and train.workers (docs/gpus.md).

    nproc_per_node x nnodes > 1: each run of the train and pretrain stages is one DDP run of that many
    ranks, launched by PyTorch's torchrun from the stage (train.batch_size is the global batch, split
    across the ranks; train.lr applies to it). nnodes > 1 also needs rdzv_endpoint, the host:port
    where the nodes meet (torchrun's c10d rendezvous). gpu_locks: a folder every queued experiment
    sees; each GPU stage takes one free GPU there for itself (`dvc queue start -j <GPUs>`)."""

    nproc_per_node: int = _bounded(1, 1, 64)
    nnodes: int = _bounded(1, 1, 1024)
    rdzv_endpoint: str | None = None
    gpu_locks: str | None = None

    @property
    def ranks(self) -> int:
        """How many DDP ranks train one run."""
        return self.nproc_per_node * self.nnodes


# host:port, the host a name or an IPv4 address (torchrun's rendezvous endpoint)
ENDPOINT_PATTERN = re.compile(r"[A-Za-z0-9][A-Za-z0-9.-]*:[0-9]{1,5}")


@dataclass(frozen=True)
class Params:
    data: DataConfig = field(default_factory=DataConfig)
    preprocess: PreprocessConfig = field(default_factory=PreprocessConfig)
    model: ModelConfig = field(default_factory=ModelConfig)
    train: TrainConfig = field(default_factory=TrainConfig)
    pretrain: PretrainConfig = field(default_factory=PretrainConfig)
    pilot: PilotConfig = field(default_factory=PilotConfig)
    loss: LossConfig = field(default_factory=LossConfig)
    augment: AugmentConfig = field(default_factory=AugmentConfig)
    # The rows are the experiment, not a default: conf/rows/ lists them, and nothing here repeats them.
    ablations: dict[str, AblationRow] = field(default_factory=dict, metadata={"names": "rows"})
    uwnet: UwnetConfig = field(default_factory=UwnetConfig)
    eval: EvalConfig = field(default_factory=EvalConfig)
    report: ReportConfig = field(default_factory=ReportConfig)
    hardware: HardwareConfig = field(default_factory=HardwareConfig)

    def start_recipe(self) -> tuple[LossConfig, AugmentConfig]:
        """The starts' loss and augmentation, Monodepth2's recipe: alpha 0.15, pretrain.smoothness,
        none of the underwater additions (their settings at defaults, so that changing them leaves the
        starts as they are), the rows' flips and colour jitter, no homomorphic filter and no filtered
        copies (a start never reads them)."""
        return (LossConfig(alpha=0.15, smoothness=self.pretrain.smoothness, automask=self.loss.automask),
                dataclasses.replace(self.augment, homomorphic=HomomorphicConfig(variants=0)))

    def ablation(self, name: str) -> tuple[LossConfig, AugmentConfig]:
        """The loss and augmentation settings of one row: the shared sections with its overrides."""
        if name not in self.ablations:
            raise ConfigError(f"params.yaml: no ablation named {_shorten(repr(name))} (have: {', '.join(self.ablations)})")
        row = self.ablations[name]
        return (merge_override(self.loss, row.loss, f"ablations.{name}.loss"),
                merge_override(self.augment, row.augment, f"ablations.{name}.augment"))


def merge_override(base, override: dict | None, key: str):
    """base (a config dataclass) with the keys of override replaced, at any depth, validated as a
    whole: errors name ``key.<path>``. Lists are replaced, not merged."""
    if override is not None and not isinstance(override, dict):
        raise ConfigError(f"params.yaml: {key} must be a mapping, got {_shorten(repr(override))}")
    return _build(type(base), _deep_merge(dataclasses.asdict(base), override or {}, key), key)


def _deep_merge(base: dict, override: dict, key: str = "") -> dict:
    merged = dict(base)
    for k, v in override.items():
        if isinstance(merged.get(k), dict) and not isinstance(v, dict):
            # null would silently reset the whole section to its defaults
            raise ConfigError(f"params.yaml: {key}.{k} must be a mapping, got {_shorten(repr(v))}")
        merged[k] = _deep_merge(merged[k], v, f"{key}.{k}") if isinstance(v, dict) else v
    return merged


# ---------------------------------------------------------------- validation
def _describe(tp) -> str:
    origin = typing.get_origin(tp)
    if origin is Literal:
        return "one of " + ", ".join(repr(v) for v in typing.get_args(tp))
    if origin in (typing.Union, types.UnionType):
        return " or ".join("null" if a is type(None) else _describe(a) for a in typing.get_args(tp))
    if origin is list:
        return f"a list of {_describe(typing.get_args(tp)[0])}"
    if origin is dict:
        return "a mapping"
    if dataclasses.is_dataclass(tp):
        return "a mapping"
    return {bool: "true or false", int: "an integer", float: "a number", str: "a string"}.get(tp, str(tp))


def _convert(tp, value, key: str, meta: dict):
    if tp is Any:  # validated where it is used (an ablation row's partial section: merge_override)
        return value
    origin = typing.get_origin(tp)
    bad = ConfigError(f"params.yaml: {key} must be {_describe(tp)}, got {_shorten(repr(value))}")
    if origin in (typing.Union, types.UnionType):
        return _convert_union(tp, value, key, meta, bad)
    if origin is Literal:
        if value not in typing.get_args(tp):
            raise bad
        return value
    if origin is list:
        if not isinstance(value, list):
            raise bad
        (item_tp,) = typing.get_args(tp)
        items = [_convert(item_tp, v, f"{key}[{i}]", meta) for i, v in enumerate(value)]
        if meta.get("names"):
            for i, item in enumerate(items):
                _check_name(item, f"{key}[{i}]")
        return items
    if origin is dict:
        if not isinstance(value, dict):
            raise bad
        _, item_tp = typing.get_args(tp)
        if meta.get("names"):
            for k in value:
                _check_name(k, f"{key} entry", ROW_PATTERN if meta["names"] == "rows" else NAME_PATTERN)
                if k in RESERVED_NAMES:
                    raise ConfigError(f"params.yaml: {key} entry {k!r} is a name the pipeline uses for its own "
                                      f"outputs ({', '.join(sorted(RESERVED_NAMES))}); choose another")
        return {str(k): _convert(item_tp, v, f"{key}.{k}", {}) for k, v in value.items()}
    if dataclasses.is_dataclass(tp):
        return _build(tp, value, key)
    if tp is bool:
        if not isinstance(value, bool):
            raise bad
        return value
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise bad
        return _check_range(value, key, meta)
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise bad
        try:
            finite = math.isfinite(value)
        except OverflowError:  # an integer too large for a float
            finite = False
        if not finite:
            raise ConfigError(f"params.yaml: {key} = {_shorten(repr(value))} must be a finite number")
        return _check_range(float(value), key, meta)
    if tp is str:
        if not isinstance(value, str):
            raise bad
        return value
    raise TypeError(f"unsupported config type {tp}")  # a bug in this module, not user input


def _convert_union(tp, value, key: str, meta: dict, bad: ConfigError):
    args = typing.get_args(tp)
    if value is None and type(None) in args:
        return None
    inner = [a for a in args if a is not type(None)]
    for option in inner:  # e.g. int | Literal["auto"]: the first that takes the value
        try:
            return _convert(option, value, key, meta)
        except ConfigError as err:
            if len(inner) == 1 or (option is int and isinstance(value, int) and not isinstance(value, bool)):
                raise  # an integer of the wrong range: say so, not "must be an integer"
            last = err
    raise bad from last


def check_row_names(ablations, source: str = "params.yaml") -> None:
    """Refuse (ConfigError, one line) a row name DVC must never put into a stage name or an output path."""
    for name in ablations or {}:
        if not isinstance(name, str) or not ROW_PATTERN.fullmatch(name):
            raise ConfigError(f"{source}: ablations entry {_shorten(repr(name))} is not a valid row name (lower-case "
                              "letters, digits and '_', a letter first)")


def _check_name(name, key: str, pattern: re.Pattern = NAME_PATTERN) -> None:
    if not isinstance(name, str) or not pattern.fullmatch(name):
        allowed = "lower-case letters, digits and '_', a letter first" if pattern is ROW_PATTERN else \
            "letters, digits, '_' and '-' only"
        raise ConfigError(f"params.yaml: {key} {_shorten(repr(name))} is not a valid name ({allowed})")
    if len(name) > MAX_NAME_LENGTH:
        raise ConfigError(f"params.yaml: {key} {_shorten(repr(name))} is {len(name)} characters long; names may "
                          f"have at most {MAX_NAME_LENGTH}")


def _check_range(value, key: str, meta: dict):
    lo, hi = meta.get("min"), meta.get("max")
    if (lo is not None and value < lo) or (hi is not None and value > hi):
        raise ConfigError(f"params.yaml: {key} = {_shorten(repr(value))} is out of range [{lo}, {hi}]")
    if meta.get("odd") and value % 2 == 0:
        raise ConfigError(f"params.yaml: {key} = {_shorten(repr(value))} must be odd")
    multiple = meta.get("multiple")
    if multiple and value % multiple:
        raise ConfigError(f"params.yaml: {key} = {_shorten(repr(value))} must be a multiple of {multiple}")
    return value


def _build(cls, data, prefix: str):
    if data is None:
        data = {}
    if not isinstance(data, dict):
        raise ConfigError(f"params.yaml: {prefix or 'the file'} must be a mapping, got {_shorten(repr(data))}")
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls)}
    unknown = sorted(set(map(str, data)) - set(fields))
    if unknown:
        where = prefix or "top level"
        raise ConfigError(f"params.yaml: unknown key {_shorten(repr(unknown[0]))} in {where} (allowed: {', '.join(fields)})")
    kwargs = {}
    for name, f in fields.items():
        if name in data:
            key = f"{prefix}.{name}" if prefix else name
            kwargs[name] = _convert(hints[name], data[name], key, dict(f.metadata))
    return cls(**kwargs)


def _check_cutoffs(augment: AugmentConfig, key: str) -> None:
    cutoffs = augment.homomorphic.cutoff_range
    low, high = cutoffs if len(cutoffs) == 2 else (1, 0)
    if not 0 <= low <= high <= 1.5:
        raise ConfigError(f"params.yaml: {key}.homomorphic.cutoff_range must be [low, high] with 0 <= low <= high "
                          "<= 1.5 (fractions of the Nyquist frequency; the paper's F0 up to 250 at 640 wide is 0.78125)")


def _check_consistency(params: Params) -> None:
    _check_cutoffs(params.augment, "augment")
    known = {c.name for c in zero_shot_rows()}
    for name in params.eval.zero_shot:
        if name not in known:
            raise ConfigError(f"params.yaml: eval.zero_shot.{_shorten(name)} is no zero-shot comparison row "
                              f"(have: {', '.join(sorted(known)) or 'none'})")
    for name in params.ablations:
        _, augment = params.ablation(name)  # every row's merged sections are validated here, once
        _check_cutoffs(augment, f"ablations.{name}.augment")
        hom = augment.homomorphic
        if hom.enabled and hom.apply_to == "input_and_target" and not params.augment.homomorphic.variants:
            raise ConfigError(f"params.yaml: ablations.{name} filters loss targets too (apply_to: input_and_target), "
                              "which reads filtered copies from the cache: set augment.homomorphic.variants >= 1")
    for key, ids in (("train.frame_ids", params.train.frame_ids), ("pretrain.frame_ids", params.pretrain.frame_ids)):
        if len(ids) < 2 or ids[0] != 0 or 0 in ids[1:] or len(set(ids)) != len(ids):
            raise ConfigError(f"params.yaml: {key} must start with 0 and list distinct non-zero source offsets, "
                              f"got {ids}")
    if not params.train.seeds:
        raise ConfigError("params.yaml: train.seeds must list at least one seed")
    if len(set(params.train.seeds)) != len(params.train.seeds):
        raise ConfigError(f"params.yaml: train.seeds must be distinct, got {params.train.seeds}")
    if not params.pretrain.seeds:
        raise ConfigError("params.yaml: pretrain.seeds must list at least one seed")
    if len(set(params.pretrain.seeds)) != len(params.pretrain.seeds):
        raise ConfigError(f"params.yaml: pretrain.seeds must be distinct, got {params.pretrain.seeds}")
    no_start = [s for s in params.train.seeds if s not in params.pretrain.seeds]
    if (params.pretrain.enabled or params.train.init_from) and no_start:
        raise ConfigError(f"params.yaml: train.seeds {no_start} have no start of their own: add them to pretrain.seeds "
                          f"(now {params.pretrain.seeds}); seed s of every row starts from start s")
    step = 2**params.uwnet.blocks
    if params.preprocess.width % step or params.preprocess.height % step:
        raise ConfigError(f"params.yaml: uwnet.blocks = {params.uwnet.blocks} needs preprocess.width and height to be "
                          f"multiples of {step}, got {params.preprocess.width}x{params.preprocess.height}")
    if params.model.min_depth >= params.model.max_depth:
        raise ConfigError("params.yaml: model.min_depth must be smaller than model.max_depth")
    if params.model.decoder == "diffnet" and params.model.encoder != "hrnet18":
        raise ConfigError(f"params.yaml: model.decoder diffnet takes HRNet's feature lists and needs model.encoder "
                          f"hrnet18, got {params.model.encoder}")
    if params.eval.min_depth >= params.eval.max_depth:
        raise ConfigError("params.yaml: eval.min_depth must be smaller than eval.max_depth")
    if not params.data.synthetic.water:
        raise ConfigError("params.yaml: data.synthetic.water must list at least one water type")
    if not params.ablations:
        raise ConfigError("params.yaml: ablations must name at least one training run")
    _check_hardware(params.hardware, params.train.batch_size)


def _check_hardware(hardware: HardwareConfig, batch_size: int) -> None:
    """The DDP and GPU-lock settings fit together: a global batch the ranks split evenly, a
    rendezvous for several nodes, and one GPU, not several ranks, for a queued experiment."""
    if batch_size % hardware.ranks:
        raise ConfigError(f"params.yaml: train.batch_size = {batch_size} must split evenly across the "
                          f"hardware.nproc_per_node x hardware.nnodes = {hardware.ranks} ranks (it is the global batch)")
    endpoint = hardware.rdzv_endpoint
    if endpoint is not None and not ENDPOINT_PATTERN.fullmatch(endpoint):
        raise ConfigError(f"params.yaml: hardware.rdzv_endpoint must be host:port, got {_shorten(repr(endpoint))}")
    if hardware.nnodes > 1 and endpoint is None:
        raise ConfigError(f"params.yaml: hardware.nnodes = {hardware.nnodes} needs hardware.rdzv_endpoint, the "
                          "host:port where the nodes meet (docs/gpus.md)")
    if hardware.gpu_locks is not None and hardware.ranks > 1:
        raise ConfigError("params.yaml: hardware.gpu_locks gives each stage one GPU; it cannot also train with "
                          f"hardware.nproc_per_node x hardware.nnodes = {hardware.ranks} ranks")


def stage_row(given: str | None, stage: str, environ: dict | None = None) -> str:
    """The ablation row a per-row stage runs for: ``given`` (--ablation, by hand), else the row in
    DVC's DVC_STAGE, ``<stage>@<row>`` (split at the last '@'). Row names never pass through a
    shell command: dvc.yaml's commands hold no interpolated names. Checked against NAME_PATTERN
    here; whether the row exists is checked by :meth:`Params.ablation`."""
    environ = os.environ if environ is None else environ
    if given is None:
        running = environ.get("DVC_STAGE", "")
        head, at, given = running.rpartition("@")
        if not at or head.rpartition(":")[2] != stage:
            raise ConfigError(f"{stage}: no row given; run it through `dvc repro {stage}@<row>` or pass --ablation "
                              f"<row> (DVC_STAGE is {_shorten(running)!r})")
    _check_name(given, f"the {stage} row")
    return given


def _shorten(text: str, limit: int = 80) -> str:
    """A value for an error message: at most ``limit`` characters."""
    return text if len(text) <= limit else text[:limit - 3] + "..."


def parse_params(data: Any) -> Params:
    """Validate a parsed params mapping into :class:`Params` (raises ConfigError)."""
    params = _build(Params, data, "")
    _check_consistency(params)
    return params


def load_params(path: str | Path = "params.yaml", environ: dict | None = None) -> Params:
    """Read and validate a params file: at most 1 MiB of UTF-8 YAML without aliases or duplicate
    keys (:mod:`uwdepth.textfiles`), every problem one ConfigError line. In a stage that
    `dvc repro` runs (DVC_STAGE set), keys edited by hand in params.yaml, which the next
    `dvc exp run` would drop, are named in one warning line (:mod:`uwdepth.composition`)."""
    params = parse_params(load_yaml(path, "params file", limit=2**20, error=ConfigError))
    if "DVC_STAGE" in (os.environ if environ is None else environ):
        warn_hand_edits(Path(path), environ)
    return params


def warn_hand_edits(path: Path, environ: dict | None = None) -> None:
    line = hand_edit_warning(hand_edits(path, path.parent / "conf", environ))
    if line:
        print(line, file=sys.stderr)


def main(argv=None) -> int:
    """`python -m uwdepth.config [params.yaml]`: validate a params file, as `make repro` does
    before DVC runs anything (one line and exit 2 when it is invalid), and name hand edits."""
    path = (argv or sys.argv[1:] or ["params.yaml"])[0]
    params = load_params(path)
    warn_hand_edits(Path(path))
    print(f"{path}: valid; rows {', '.join(params.ablations)}")
    return 0


if __name__ == "__main__":
    from uwdepth.errors import run_cli

    sys.exit(run_cli(main))
