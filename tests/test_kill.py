"""The written guarantee under `dvc repro`: a stage killed with SIGKILL mid-way leaves every output
complete or absent, the next `dvc repro` re-runs it to the same outputs as an uninterrupted run,
no staging folder (.tmp-*) is left behind, and `dvc status` is clean. Outputs named after a row
persist (DVC keeps them): a kill leaves the old ones, complete, until the stage next writes them."""

import filecmp
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from conftest import make_project, run_cmd

ENV = {"DVC_NO_ANALYTICS": "1", "TQDM_DISABLE": "1", "OMP_NUM_THREADS": "1"}
# A little more work per stage than the other tiny projects, so that a kill lands mid-stage.
BIGGER = {"data": {"synthetic": {"frames": 24, "width": 128, "height": 80}},
          "augment": {"homomorphic": {"variants": 6}}, "preprocess": {"width": 96, "height": 64}}


@pytest.fixture(scope="module")
def project(tmp_path_factory):
    work, _ = make_project(tmp_path_factory.mktemp("kill"), BIGGER)
    run_cmd(["dvc", "repro"], work, env_extra=ENV)
    return work


def kill_when(work: Path, stage: str, started: str, timeout: float = 300) -> None:
    """Force-run one stage with `dvc repro -f -s` and SIGKILL its whole process group as soon as a
    path matching `started` (a glob under work: the stage's staging sibling) exists."""
    env = {**os.environ, **ENV, "PATH": f"{os.path.dirname(sys.executable)}:{os.environ['PATH']}"}
    proc = subprocess.Popen(["dvc", "repro", "-f", "-s", stage], cwd=work, env=env, stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL, start_new_session=True)
    deadline = time.time() + timeout
    while not list(work.glob(started)):
        assert proc.poll() is None, f"{stage} ended before it could be killed"
        assert time.time() < deadline, f"{stage}: {started} never appeared"
        time.sleep(0.005)
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()


def snapshot(work: Path, outputs: list[str], into: Path) -> None:
    for out in outputs:
        source, target = work / out, into / out
        target.parent.mkdir(parents=True, exist_ok=True)
        (shutil.copytree(source, target, symlinks=True) if source.is_dir() else shutil.copy2(source, target))


def same_tree(a: Path, b: Path) -> bool:
    if a.is_file() or b.is_file():
        return a.is_file() and b.is_file() and filecmp.cmp(a, b, shallow=False)
    cmp = filecmp.dircmp(a, b)
    if cmp.left_only or cmp.right_only or cmp.funny_files:
        return False
    _, mismatch, errors = filecmp.cmpfiles(a, b, cmp.common_files, shallow=False)
    return not mismatch and not errors and all(same_tree(a / d, b / d) for d in cmp.common_dirs)


def half_written(work: Path, outputs: list[str], reference: Path) -> list[str]:
    """The outputs that exist but differ from the uninterrupted run's copy under reference."""
    return [out for out in outputs if (work / out).exists() and not same_tree(work / out, reference / out)]


def leftovers(work: Path) -> list[Path]:
    return [p for p in work.rglob(".tmp-*") if ".dvc" not in p.parts and ".git" not in p.parts] + \
           [p for p in work.rglob(".old-*") if ".dvc" not in p.parts and ".git" not in p.parts]


STAGES = [  # stage, the staging sibling that shows it has started writing, its outputs
    ("download_split", "data/.tmp-raw~*", ["data/raw", "data/splits", "reports/data.json"]),
    ("preprocess", "data/.tmp-cache~*", ["data/cache", "reports/preprocess.json"]),
    ("evaluate@baseline", "data/eval/.tmp-baseline~*", ["data/eval/baseline", "reports/eval/baseline.json"]),
    ("report", "reports/.tmp-figures~*", ["reports/figures", "reports/results.md", "reports/run.json",
                                          "reports/ablation.md", "reports/ablation.csv", "reports/claims.json",
                                          "reports/metrics", "reports/curves"]),
]


@pytest.mark.slow
@pytest.mark.parametrize("stage, started, outputs", STAGES, ids=[s[0] for s in STAGES])
def test_killed_stage_reruns_to_the_same_outputs(project, tmp_path, stage, started, outputs):
    snapshot(project, outputs, tmp_path / "uninterrupted")
    kill_when(project, stage, started)
    persisted = "@" in stage  # a row's outputs: DVC kept the old ones, so the stage reads as up to date
    status = run_cmd(["dvc", "status", stage], project, env_extra=ENV)
    assert ("up to date" in status) == persisted  # the kill landed mid-stage
    assert half_written(project, outputs, tmp_path / "uninterrupted") == []  # complete or absent
    assert all((project / out).exists() for out in outputs) or not persisted
    run_cmd(["dvc", "repro", *(["-f", "-s"] if persisted else []), stage], project, env_extra=ENV)
    for out in outputs:
        assert same_tree(project / out, tmp_path / "uninterrupted" / out), f"{out} differs after the re-run"
    assert leftovers(project) == []
    assert "up to date" in run_cmd(["dvc", "status"], project, env_extra=ENV)


def _train_until(work: Path, stage: str, checkpoint: Path, timeout: float = 300) -> None:
    env = {**os.environ, **ENV, "PATH": f"{os.path.dirname(sys.executable)}:{os.environ['PATH']}"}
    proc = subprocess.Popen(["dvc", "repro", stage], cwd=work, env=env, stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL, start_new_session=True)
    deadline = time.time() + timeout
    while not checkpoint.exists():
        assert proc.poll() is None, "training ended before it could be killed"
        assert time.time() < deadline
        time.sleep(0.05)
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()


@pytest.mark.slow
def test_killed_training_resumes_to_the_same_weights_and_curves(tmp_path):
    overrides = {"train": {"steps": 30, "checkpoint_every": 10, "log_every": 5, "threads": 1}}
    straight, _ = make_project(tmp_path / "a", overrides)
    run_cmd(["dvc", "repro", "train@baseline"], straight, env_extra=ENV)

    killed, _ = make_project(tmp_path / "b", overrides)
    run_cmd(["dvc", "repro", "pretrain"], killed, env_extra=ENV)
    _train_until(killed, "train@baseline", killed / "data/checkpoints/baseline/s0/state.pt")
    assert not (killed / "data/models/baseline").exists()  # DVC removed the old output; no half of a new one
    run_cmd(["dvc", "repro", "train@baseline"], killed, env_extra=ENV)
    import json

    summary = json.loads((killed / "reports/train/baseline.json").read_text())
    assert summary["runs"]["s0"]["resumed_from"] >= 10
    assert same_tree(straight / "data/models/baseline", killed / "data/models/baseline")
    for tsv in ("loss.tsv", "reprojection.tsv"):  # the curves continue from the checkpoint, no step twice
        a, b = (w / "reports/train/baseline/s0/plots/metrics" / tsv for w in (straight, killed))
        assert a.read_text() == b.read_text()
    assert leftovers(killed) == []
    assert "up to date" in run_cmd(["dvc", "status", "train@baseline"], killed, env_extra=ENV)


def test_the_check_catches_a_stage_that_writes_in_place(tmp_path):
    """The kill tests can fail: a stage writing its folder in place, killed between two files,
    leaves a half-written output that the check reports."""
    work = tmp_path / "toy"
    work.mkdir()
    for command in (["git", "init", "-q"], ["dvc", "init", "-q"]):
        run_cmd(command, work, env_extra=ENV)
    writer = ("import pathlib, time; out = pathlib.Path('out'); out.mkdir(); (out / 'a').write_text('a'); "
              "time.sleep(60); (out / 'b').write_text('b')")
    (work / "dvc.yaml").write_text(f"stages:\n  inplace:\n    cmd: {sys.executable} -c \"{writer}\"\n"
                                   "    outs:\n      - out:\n          cache: false\n")
    reference = tmp_path / "uninterrupted" / "out"
    reference.mkdir(parents=True)
    (reference / "a").write_text("a")
    (reference / "b").write_text("b")
    kill_when(work, "inplace", "out/a", timeout=60)
    assert half_written(work, ["out"], tmp_path / "uninterrupted") == ["out"]


REPORT_OUTPUTS = STAGES[-1][2]


def _mark_old(work: Path) -> None:
    """Make the current report outputs recognisably old, so that a mix of old and new would show."""
    for out in REPORT_OUTPUTS:
        path = work / out
        (path / "old.txt").write_text("old") if path.is_dir() else path.write_text(path.read_text() + "\nold\n")


@pytest.mark.slow
@pytest.mark.parametrize("exchange", [True, False], ids=["exchange", "two-renames"])
def test_a_publish_killed_between_two_renames_leaves_old_or_new(project, tmp_path, exchange):
    from uwdepth import atomic

    snapshot(project, REPORT_OUTPUTS, tmp_path / "new")
    env = {**os.environ, **ENV, "PATH": f"{os.path.dirname(sys.executable)}:{os.environ['PATH']}"}
    env.update({} if exchange else {atomic.NO_EXCHANGE_ENV: "1"})
    renames = len(REPORT_OUTPUTS) * (1 if exchange else 2)
    for killed_after in sorted({1, renames // 2, renames - 1}):  # the first, a middle and the last-but-one
        # The stage run alone: each output is the old one or the new one (with two renames, one may be
        # missing until the next staging of it puts the old copy back), never a mix inside one output.
        _mark_old(project)
        snapshot_old = tmp_path / f"old{killed_after}"
        snapshot(project, REPORT_OUTPUTS, snapshot_old)
        result = subprocess.run([sys.executable, "stages/report.py"], cwd=project,
                                env={**env, atomic.FAULT_ENV: str(killed_after), atomic.FAULT_ROOT_ENV: str(project)},
                                capture_output=True)
        assert result.returncode == 137
        for out in REPORT_OUTPUTS:
            atomic.clear_stale(project / out)
            assert same_tree(project / out, tmp_path / "new" / out) or same_tree(project / out, snapshot_old / out), \
                (killed_after, out)
        assert leftovers(project) == []
        shutil.rmtree(snapshot_old)
    # Under dvc repro, which deletes the old outputs before the stage runs: killed after 3 of the
    # renames, the next `dvc repro` ends with the new outputs and a clean status.
    _mark_old(project)
    faulty = {**env, atomic.FAULT_ENV: "3", atomic.FAULT_ROOT_ENV: str(project)}
    killed = subprocess.run(["dvc", "repro", "-f", "-s", "report"], cwd=project, env=faulty,
                            capture_output=True)
    assert killed.returncode != 0
    run_cmd(["dvc", "repro", "report"], project, env_extra=ENV)
    assert [out for out in REPORT_OUTPUTS if not same_tree(project / out, tmp_path / "new" / out)] == []
    assert leftovers(project) == []
    assert "up to date" in run_cmd(["dvc", "status"], project, env_extra=ENV)

