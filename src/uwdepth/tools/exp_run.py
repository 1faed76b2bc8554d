"""What the project adds to `dvc exp run`: hand edits to params.yaml are never dropped unseen, and
`dvc exp run --dry` prints its plan on a fresh clone. `make params` (`python -m
uwdepth.tools.exp_run --compose`) composes params.yaml the same way and refuses to drop hand edits too.

With Hydra composition on (.dvc/config), every `dvc exp run` composes params.yaml afresh from conf/
and its -S overrides. Just before composing, DVC loads Hydra's plugins from the repository root,
which imports `hydra_plugins/uwdepth_exp_run.py`, which calls `on_exp_run` here, inside DVC's own
process. Both helpers act only there: DVC's composing frame (`dvc exp run`, or `Repo.experiments.run`
from Python) is on the stack. The guard fails closed: where this DVC lacks what it reads (the
composing frame, the command-line parser, the run cache's hook), the run stops in one line naming
the DVC version; pyproject.toml pins the range it is tested with. Hydra loads the plugin once per
process; it then wraps DVC's compose_and_dump, so that every later experiment there is checked too.

- Hand edits: the edit is still in the working tree at that moment (DVC has re-applied the
  workspace), so it can be named and the run refused before anything is overwritten. Not a hand
  edit: params.yaml as this run composes it (conf/ and the run's own -S), or exactly as some
  composition wrote it: at HEAD, in an earlier experiment (`dvc exp run` leaves its params in the
  workspace, and `dvc exp apply` restores them), or by the last `make params`. So an edit to
  conf/ alone composes as usual. (An experiment run with --no-hydra keeps its hand-edited
  params.yaml in its commit; a later plain `dvc exp run` composes from conf/ over it.)
- Row names: a composed params.yaml whose `ablations` hold a name other than `[a-z][a-z0-9_]*` is
  refused in one line (DVC would put it into stage names and output paths).
- Dry runs: DVC's dry run asks its run cache about each stage it would run, and that lookup
  hashes every dependency, so the first stage whose input an earlier (not run) stage would make
  fails with "No such file" (DVC issue 9021). A stage with a missing dependency cannot be
  restored from the run cache in any case; saying so up front lets the dry run print it and go on.
  A real run never reaches a stage before its dependencies exist, so nothing else changes.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

LAST_COMPOSED = Path(".dvc/tmp/uwdepth-composed-params")  # the blob id make params last wrote
TESTED_DVC = ">=3.49,<3.68"  # the range pyproject.toml pins: the DVC this guard is tested with
PARAMS = "params.yaml"


def exp_run_args(argv: list[str]):
    """DVC's parsed arguments when argv is `dvc ... exp run ...` (or `experiments run`) with
    Hydra composing, else None."""
    words = set(argv[1:])
    if "run" not in words or not words & {"exp", "experiments"}:
        return None  # a stage, make params, or another DVC command: not worth parsing
    from dvc.cli import parse_args
    from dvc.commands.experiments.run import CmdExperimentsRun

    try:
        args = parse_args(list(argv[1:]))
    except (SystemExit, Exception):  # what DVC's own parser refuses, it refuses next anyway
        return None
    if getattr(args, "func", None) is not CmdExperimentsRun or getattr(args, "no_hydra", False):
        return None
    return args


def _git(root: Path, *args: str, stdin: str | None = None) -> str:
    """git's output, or "" where it fails or there is no git: then no file counts as composed, and
    the keys are compared by composing instead."""
    try:
        done = subprocess.run(["git", *args], cwd=root, input=stdin, capture_output=True, text=True)
    except OSError:
        return ""
    return done.stdout if done.returncode == 0 else ""


def composed_blobs(root: Path) -> set[str]:
    """Git blob ids of params.yaml as a composition wrote it: at HEAD, in every experiment commit
    under refs/exps, and as make params last wrote it. Paths are relative to root, which may be a
    subfolder of the git repository."""
    refs = _git(root, "for-each-ref", f"--format=%(objectname):./{PARAMS}", "refs/exps")
    found = _git(root, "cat-file", "--batch-check=%(objectname) %(objecttype)", stdin=f"HEAD:./{PARAMS}\n" + refs)
    blobs = {line.split()[0] for line in found.splitlines() if line.endswith(" blob")}
    last = root / LAST_COMPOSED
    recorded = last.read_text().strip() if last.is_file() else ""
    return blobs | ({recorded} if recorded else set())


COMPARE = """
import json, sys, tempfile
from pathlib import Path
import yaml
from dvc.utils.hydra import compose_and_dump
from uwdepth.composition import differing_keys
params = yaml.safe_load(Path("params.yaml").read_text())
found = []
for overrides in json.loads(sys.argv[1]):
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "params.yaml"
        try:
            compose_and_dump(str(out), str(Path("conf").resolve()), None, "config", ".", overrides)
        except Exception:
            if overrides:
                continue  # a sweep (a=1,2) composes only without its overrides
            raise
        found.append(set(differing_keys(params, yaml.safe_load(out.read_text()))))
print(json.dumps(sorted(set.intersection(*found))))
"""


def hand_edited_keys(root: Path, overrides: list[str] | None = None) -> list[str]:
    """Keys of root/params.yaml that differ both from conf/'s composition and from this run's (with
    its -S overrides), where the file is not as some composition wrote it. A key only the run's own
    -S changes, or a file as the same run composed it before, is no hand edit.

    Composes in a fresh process: inside `dvc exp run`, DVC is in the middle of loading Hydra's
    plugins, and composing in-process would load them again from inside themselves."""
    from dvc.exceptions import DvcException

    params = root / PARAMS
    if not params.is_file() or not (root / "conf" / "config.yaml").is_file():
        return []
    blob = _git(root, "hash-object", str(params.resolve())).strip()
    if blob and blob in composed_blobs(root):
        return []
    done = subprocess.run([sys.executable, "-c", COMPARE, json.dumps([[], *([overrides] if overrides else [])])],
                          cwd=root, capture_output=True, text=True)
    if done.returncode != 0:
        reason = (done.stderr.strip().splitlines() or ["no output"])[-1]
        raise DvcException(f"cannot compose conf/ to check params.yaml for hand edits: {reason}")
    return json.loads(done.stdout.strip().splitlines()[-1])


def refusal(keys: list[str], command: str = "dvc exp run") -> str:
    """One line naming the hand-edited keys and the ways on."""
    shown = ", ".join(keys[:6]) + (f" and {len(keys) - 6} more" if len(keys) > 6 else "")
    return (f"params.yaml has hand edits at {shown}, which {command} would drop (it composes params.yaml "
            "from conf/): make them in conf/ (config.yaml, or the conf/rows or profile file that sets them), "
            "pass them as -S key=value, or discard them with git checkout params.yaml")


def refuse_lost_hand_edits(root: Path, overrides: list[str] | None = None) -> None:
    """Raises DVC's own error (one line, non-zero exit) when the composition would drop hand edits."""
    keys = hand_edited_keys(Path(root), overrides)
    if keys:
        from dvc.exceptions import DvcException

        raise DvcException(refusal(keys))


def let_dry_runs_pass_missing_inputs() -> None:
    """Makes DVC's run-cache lookup decline, rather than hash, a stage whose dependency is missing."""
    from dvc.stage import cache

    if getattr(cache._can_hash, "passes_missing_inputs", False):
        return
    can_hash = cache._can_hash

    def can_hash_present_inputs(stage) -> bool:
        # a stage with a non-local dependency is declined by the original as well: never probe it
        return all(dep.protocol == "local" and dep.exists for dep in stage.deps) and can_hash(stage)

    can_hash_present_inputs.passes_missing_inputs = True
    cache._can_hash = can_hash_present_inputs


def _inside_experiments(frame) -> bool:
    """Whether DVC's experiments code is on the stack from frame up."""
    while frame is not None:
        if frame.f_globals.get("__name__", "").startswith("dvc.repo.experiments"):
            return True
        frame = frame.f_back
    return False


def _composing_an_experiment() -> list[str] | None:
    """This run's -S overrides of params.yaml when the caller is DVC composing params.yaml for an
    experiment (`dvc exp run`, or Repo.experiments.run from Python), else None. Read from DVC's own
    compose_and_dump frame, which holds them; inside DVC's experiments code without that frame (a DVC
    that composes elsewhere) raises ImportError, so that the guard refuses rather than passes."""
    frame, overrides = sys._getframe(1), None
    experiments = _inside_experiments(frame)
    while frame is not None:
        if frame.f_globals.get("__name__") == "dvc.utils.hydra" and frame.f_code.co_name == "compose_and_dump":
            if Path(str(frame.f_locals.get("output_file", ""))).name != PARAMS:
                return None
            overrides = list(frame.f_locals.get("overrides") or [])
        frame = frame.f_back
    if experiments and overrides is None:
        raise ImportError("DVC composes experiments' params without dvc.utils.hydra.compose_and_dump")
    return overrides if experiments else None


def guard_every_composition() -> None:
    """Check every later composition of an experiment's params.yaml in this process too. Hydra loads
    the plugin once per process, perhaps for a composition of uwdepth's own (a stage's hand-edit
    warning, make params); DVC's compose_and_dump, wrapped here, runs for every experiment."""
    from dvc.utils import hydra as dvc_hydra

    original = dvc_hydra.compose_and_dump
    if getattr(original, "checks_hand_edits", False):
        return

    def compose_and_dump(output_file, config_dir, config_module, config_name, plugins_path, overrides):
        if _inside_experiments(sys._getframe(1)) and Path(str(output_file)).name == PARAMS:
            refuse_lost_hand_edits(Path(str(output_file)).resolve().parent, list(overrides or []))
        result = original(output_file, config_dir, config_module, config_name, plugins_path, overrides)
        refuse_bad_row_names(Path(str(output_file)))
        return result

    compose_and_dump.checks_hand_edits = True
    dvc_hydra.compose_and_dump = compose_and_dump


def refuse_bad_row_names(params: Path) -> None:
    """A composed params.yaml whose rows DVC would turn into stage names and output paths: refused in
    one line before DVC reads it (a name like ../../docs would name a tracked folder as an output)."""
    import yaml
    from dvc.exceptions import DvcException

    from uwdepth.config import check_row_names
    from uwdepth.errors import ConfigError

    try:
        check_row_names((yaml.safe_load(params.read_text()) or {}).get("ablations"), "composed params.yaml")
    except ConfigError as err:
        raise DvcException(str(err)) from None


def on_exp_run(root: Path, argv: list[str] | None = None) -> None:
    """Inside DVC's composition of an experiment's params.yaml: refuse to drop hand edits (and, for
    `dvc exp run --dry`, let the dry run print); then guard every later composition in this process.
    Fails closed: if this DVC no longer has what the guard needs, the run stops with one line naming
    the DVC version."""
    try:
        guard_every_composition()
        overrides = _composing_an_experiment()
        args = exp_run_args(sys.argv if argv is None else argv)
        if overrides is None and args is not None:  # the command line says exp run, the frames do not
            raise ImportError("DVC's exp run no longer composes through dvc.utils.hydra.compose_and_dump")
        if overrides is not None:
            refuse_lost_hand_edits(root, overrides)
        if args is not None and getattr(args, "dry", False):
            let_dry_runs_pass_missing_inputs()
    except (ImportError, AttributeError) as err:
        from dvc import __version__
        from dvc.exceptions import DvcException

        raise DvcException(f"cannot check params.yaml for hand edits with DVC {__version__} ({err}); uwdepth is "
                           f"tested with dvc{TESTED_DVC}: install that (pip install 'dvc{TESTED_DVC}'), or run "
                           "dvc exp run --no-hydra") from None


def compose_params(root: Path, force: bool = False) -> str | None:
    """Writes root/params.yaml as conf/ composes it; returns the refusal instead when that would drop
    hand edits and force is off."""
    keys = [] if force else hand_edited_keys(Path(root))
    if keys:
        return refusal(keys, "make params") + " (make params FORCE=1 drops them)"
    from dvc.utils.hydra import compose_and_dump

    params = Path(root) / PARAMS
    composed = Path(root) / ".composing.params.yaml"  # the suffix picks the YAML writer
    compose_and_dump(str(composed), str((Path(root) / "conf").resolve()), None, "config", str(Path(root)), [])
    try:
        refuse_bad_row_names(composed)  # before params.yaml is replaced
    except Exception:
        composed.unlink(missing_ok=True)
        raise
    composed.replace(params)
    blob = _git(Path(root), "hash-object", str(params.resolve())).strip()
    if blob:
        record = Path(root) / LAST_COMPOSED
        record.parent.mkdir(parents=True, exist_ok=True)
        record.write_text(blob)
    return None


if __name__ == "__main__":
    import argparse

    parser = argparse.ArgumentParser(prog="python -m uwdepth.tools.exp_run", description="Compose params.yaml from conf/.")
    parser.add_argument("--compose", action="store_true", required=True, help="write params.yaml from conf/")
    parser.add_argument("--force", action="store_true", help="drop hand edits made to params.yaml")
    try:
        problem = compose_params(Path("."), parser.parse_args().force)
    except Exception as err:  # a DvcException from the check: one line, as for any bad param  # noqa: BLE001
        problem = str(err)
    if problem:
        print(f"error: {problem}", file=sys.stderr)
        sys.exit(2)
