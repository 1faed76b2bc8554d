"""params.yaml against what conf/ composes: the keys a hand edit changed.

`dvc repro` reads params.yaml as it is, but every `dvc exp run` composes it again from conf/ (and
its -S overrides), so an edit made to params.yaml alone is dropped there without a word from DVC.
A stage run by `dvc repro` therefore says which keys differ from conf/'s composition, before an
experiment would drop them. Inside an experiment DVC has already composed the file (DVC_EXP_NAME
is set) and nothing is checked. The composition is cached by the content of params.yaml and
conf/, so the check costs one hash on most runs.
"""

from __future__ import annotations

import hashlib
import json
import os
import tempfile
from pathlib import Path

import yaml

CACHE = Path(".dvc/tmp/uwdepth-composition.json")


def differing_keys(params, composed, prefix: str = "") -> list[str]:
    """Dotted keys whose values differ between two nested mappings (added or removed keys too)."""
    if not isinstance(params, dict) or not isinstance(composed, dict):
        return [] if params == composed else [prefix or "(the whole file)"]
    keys = []
    for key in sorted(set(params) | set(composed), key=str):
        name = f"{prefix}.{key}" if prefix else str(key)
        if key not in params or key not in composed:
            keys.append(name)
        else:
            keys += differing_keys(params[key], composed[key], name)
    return keys


def compose(conf_dir: Path) -> dict:
    """What `make params` (DVC's Hydra composition, no overrides) writes from conf_dir."""
    from dvc.utils.hydra import compose_and_dump

    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "params.yaml"
        compose_and_dump(str(out), str(Path(conf_dir).resolve()), None, "config", ".", [])
        return yaml.safe_load(out.read_text())


def hand_edits(params_path: Path = Path("params.yaml"), conf_dir: Path = Path("conf"),
               environ: dict | None = None) -> list[str]:
    """The keys of params_path that differ from conf_dir's composition; [] inside `dvc exp run`,
    without conf/, or where DVC's composer is not installed."""
    environ = os.environ if environ is None else environ
    if "DVC_EXP_NAME" in environ or not (Path(conf_dir) / "config.yaml").is_file():
        return []
    digest = hashlib.sha256(Path(params_path).read_bytes())
    for path in sorted(Path(conf_dir).rglob("*.yaml")):
        digest.update(str(path).encode() + path.read_bytes())
    key = digest.hexdigest()
    try:
        cached = json.loads(CACHE.read_text())
        if cached.get("key") == key:
            return cached["differ"]
    except (OSError, ValueError, AttributeError):
        pass
    try:
        differ = differing_keys(yaml.safe_load(Path(params_path).read_text()), compose(conf_dir))
    except ImportError:
        return []
    if CACHE.parent.is_dir():
        CACHE.write_text(json.dumps({"key": key, "differ": differ}))
    return differ


def hand_edit_warning(keys: list[str]) -> str | None:
    """One line for the keys a hand edit changed, or None."""
    if not keys:
        return None
    shown = ", ".join(keys[:6]) + (f" and {len(keys) - 6} more" if len(keys) > 6 else "")
    return (f"warning: params.yaml differs from what conf/ composes at {shown}: dvc repro uses it as it is, but "
            "dvc exp run composes params.yaml again from conf/ and drops these; make lasting edits in "
            "conf/config.yaml (then make params) or pass them as -S key=value")
