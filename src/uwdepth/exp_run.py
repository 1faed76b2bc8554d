"""What the project adds to `dvc exp run`: hand edits to params.yaml are never dropped unseen, and
`dvc exp run --dry` prints its plan on a fresh clone. `make params` (`python -m uwdepth.exp_run
--compose`) composes params.yaml the same way and refuses to drop hand edits too.

With Hydra composition on (.dvc/config), every `dvc exp run` composes params.yaml afresh from conf/
and its -S overrides. Just before composing, DVC loads Hydra's plugins from the repository root,
which imports `hydra_plugins/uwdepth_exp_run.py`, which calls `on_exp_run` here, inside DVC's own
process. Both helpers act only there (the command line is `dvc ... exp run ...`).

- Hand edits: the edit is still in the working tree at that moment (DVC has re-applied the
  workspace), so it can be named and the run refused before anything is overwritten. Not a hand
  edit: params.yaml as conf/ composes it, or exactly as some composition wrote it: at HEAD, in an
  earlier experiment (`dvc exp run` leaves its params in the workspace, and `dvc exp apply`
  restores them), or by the last `make params`. So an edit to conf/ alone composes as usual.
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


def in_exp_run(argv: list[str]) -> bool:
    """Whether argv is DVC's `dvc [options] exp run ...` (`dvc exp run --no-hydra` composes nothing)."""
    words = list(argv[1:])
    return any(a == "exp" and b == "run" for a, b in zip(words, words[1:])) and "--no-hydra" not in words


LAST_COMPOSED = Path(".dvc/tmp/uwdepth-composed-params")  # the blob id make params last wrote


def _git(root: Path, *args: str, stdin: str | None = None) -> str:
    done = subprocess.run(["git", *args], cwd=root, input=stdin, capture_output=True, text=True)
    return done.stdout if done.returncode == 0 else ""


def composed_blobs(root: Path) -> set[str]:
    """Git blob ids of params.yaml as a composition wrote it: at HEAD, in every experiment commit
    under refs/exps, and as make params last wrote it."""
    refs = _git(root, "for-each-ref", "--format=%(objectname):params.yaml", "refs/exps")
    found = _git(root, "cat-file", "--batch-check=%(objectname) %(objecttype)", stdin="HEAD:params.yaml\n" + refs)
    blobs = {line.split()[0] for line in found.splitlines() if line.endswith(" blob")}
    last = root / LAST_COMPOSED
    return blobs | ({last.read_text().strip()} if last.is_file() else set())


def hand_edited_keys(root: Path) -> list[str]:
    """Keys of root/params.yaml that a composition now would drop, where the file is not as some
    composition wrote it (an edit to conf/ alone is not a hand edit: composing is what it needs).

    Composes in a fresh process: inside `dvc exp run`, DVC is in the middle of loading Hydra's
    plugins, and composing in-process would load them again from inside themselves."""
    params = root / "params.yaml"
    if not params.is_file() or not (root / "conf" / "config.yaml").is_file():
        return []
    if _git(root, "hash-object", str(params.resolve())).strip() in composed_blobs(root):
        return []
    script = ("import json; from pathlib import Path; from uwdepth.composition import hand_edits; "
              "print(json.dumps(hand_edits(Path('params.yaml'), Path('conf'), {})))")
    done = subprocess.run([sys.executable, "-c", script], cwd=root, capture_output=True, text=True)
    if done.returncode != 0:
        return []
    return json.loads(done.stdout.strip().splitlines()[-1])


def refusal(keys: list[str], command: str = "dvc exp run") -> str:
    """One line naming the hand-edited keys and the ways on."""
    shown = ", ".join(keys[:6]) + (f" and {len(keys) - 6} more" if len(keys) > 6 else "")
    return (f"params.yaml has hand edits at {shown}, which {command} would drop (it composes params.yaml "
            "from conf/): make them in conf/config.yaml, pass them as -S key=value, "
            "or discard them with git checkout params.yaml")


def refuse_lost_hand_edits(root: Path) -> None:
    """Raises DVC's own error (one line, non-zero exit) when the composition would drop hand edits."""
    keys = hand_edited_keys(Path(root))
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
        return all(dep.exists for dep in stage.deps) and can_hash(stage)

    can_hash_present_inputs.passes_missing_inputs = True
    cache._can_hash = can_hash_present_inputs


def on_exp_run(root: Path, argv: list[str] | None = None) -> None:
    """Both, when argv is `dvc exp run` (the dry-run fix only with --dry)."""
    argv = sys.argv if argv is None else argv
    if not in_exp_run(argv):
        return
    refuse_lost_hand_edits(root)
    if "--dry" in argv:
        let_dry_runs_pass_missing_inputs()


def compose_params(root: Path, force: bool = False) -> str | None:
    """Writes root/params.yaml as conf/ composes it; returns the refusal instead when that would drop
    hand edits and force is off."""
    keys = [] if force else hand_edited_keys(Path(root))
    if keys:
        return refusal(keys, "make params") + " (make params FORCE=1 drops them)"
    from dvc.utils.hydra import compose_and_dump

    params = Path(root) / "params.yaml"
    compose_and_dump(str(params), str((Path(root) / "conf").resolve()), None, "config", str(Path(root)), [])
    if (Path(root) / LAST_COMPOSED).parent.is_dir():
        (Path(root) / LAST_COMPOSED).write_text(_git(Path(root), "hash-object", str(params.resolve())))
    return None


if __name__ == "__main__":
    import argparse

    parser = argparse.ArgumentParser(prog="python -m uwdepth.exp_run", description="Compose params.yaml from conf/.")
    parser.add_argument("--compose", action="store_true", required=True, help="write params.yaml from conf/")
    parser.add_argument("--force", action="store_true", help="drop hand edits made to params.yaml")
    problem = compose_params(Path("."), parser.parse_args().force)
    if problem:
        print(f"error: {problem}", file=sys.stderr)
        sys.exit(2)
