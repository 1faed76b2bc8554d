"""Outputs complete or absent: staged siblings, published together, stale ones cleared, umask modes, valid JSON."""

import json
import os
import stat

import pytest

from uwdepth import atomic


def test_outputs_are_published_together_or_not_at_all(tmp_path):
    (tmp_path / "old").mkdir()
    (tmp_path / "old" / "keep.txt").write_text("previous")
    with pytest.raises(RuntimeError):
        with atomic.stage_outputs() as out:
            folder = out.dir(tmp_path / "old")
            (folder / "new.txt").write_text("half")
            out.write_json(tmp_path / "summary.json", {"a": 1})
            raise RuntimeError("the stage failed after writing some outputs")
    assert (tmp_path / "old" / "keep.txt").read_text() == "previous" and not (tmp_path / "summary.json").exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["old"]
    with atomic.stage_outputs() as out:
        (out.dir(tmp_path / "old") / "new.txt").write_text("whole")
        out.write_json(tmp_path / "summary.json", {"a": 1})
        assert not (tmp_path / "summary.json").exists()  # nothing published before the block ends
    assert [p.name for p in (tmp_path / "old").iterdir()] == ["new.txt"]
    assert json.loads((tmp_path / "summary.json").read_text()) == {"a": 1}
    assert sorted(p.name for p in tmp_path.iterdir()) == ["old", "summary.json"]


def test_stale_staging_siblings_of_a_killed_writer_are_removed_next_time(tmp_path):
    (tmp_path / ".tmp-cache~abc123").mkdir()
    (tmp_path / ".tmp-cache~abc123" / "frames.npy").write_bytes(b"half a file")
    (tmp_path / ".tmp-metrics.json~x9").write_text("{")
    (tmp_path / ".old-cache~zz").mkdir()
    (tmp_path / ".tmp-cache_other~keep").mkdir()  # another output's sibling stays
    with atomic.atomic_dir(tmp_path / "cache") as out:
        (out / "manifest.json").write_text("{}")
    atomic.atomic_write_json(tmp_path / "metrics.json", {})
    assert sorted(p.name for p in tmp_path.iterdir()) == [".tmp-cache_other~keep", "cache", "metrics.json"]


def test_modes_follow_the_umask(tmp_path):
    """The umask is read once, when the process starts writing outputs, so it is set here in a child."""
    import subprocess
    import sys

    script = ("import sys; from pathlib import Path; from uwdepth import atomic; root = Path(sys.argv[1])\n"
              "with atomic.atomic_dir(root / 'folder') as out:\n    (out / 'f').write_text('x')\n"
              "atomic.atomic_write_text(root / 'file.txt', 'x')\n")
    subprocess.run([sys.executable, "-c", script, str(tmp_path)], check=True, preexec_fn=lambda: os.umask(0o027))
    assert stat.S_IMODE((tmp_path / "folder").stat().st_mode) == 0o750
    assert stat.S_IMODE((tmp_path / "file.txt").stat().st_mode) == 0o640


def test_json_outputs_write_null_for_nan_and_infinity(tmp_path):
    atomic.atomic_write_json(tmp_path / "m.json", {"bg_error": float("nan"), "rows": [1.0, float("inf")]})
    text = (tmp_path / "m.json").read_text()
    assert "NaN" not in text and "Infinity" not in text
    assert json.loads(text) == {"bg_error": None, "rows": [1.0, None]}


def test_a_failed_rename_puts_the_previous_output_back(tmp_path, monkeypatch):
    target = tmp_path / "models"
    target.mkdir()
    (target / "old.pth").write_text("previous")
    new = tmp_path / "staged"
    new.mkdir()
    real = os.replace

    def failing(src, dst):
        if str(src) == str(new):
            raise OSError("no space left on device")
        return real(src, dst)

    monkeypatch.setattr(atomic.os, "replace", failing)
    with pytest.raises(OSError):
        atomic.replace_dir(new, target)
    assert (target / "old.pth").read_text() == "previous"
    assert not list(tmp_path.glob(".old-*"))


def test_glob_characters_in_a_name_do_not_reach_other_outputs(tmp_path):
    (tmp_path / ".tmp-run1~abc").mkdir()  # another output's staging sibling
    atomic.atomic_write_text(tmp_path / "run[12]", "x")
    assert (tmp_path / ".tmp-run1~abc").exists()


PUBLISHER = """
import sys
from pathlib import Path
from uwdepth import atomic
root = Path(sys.argv[1])
with atomic.stage_outputs() as out:
    for name in ("a", "b"):
        (out.dir(root / name) / "f.txt").write_text("new " + name)
    out.write_text(root / "c.json", "new c")
"""


def _outputs(root):
    return {"a": (root / "a" / "f.txt").read_text() if (root / "a").exists() else None,
            "b": (root / "b" / "f.txt").read_text() if (root / "b").exists() else None,
            "c": (root / "c.json").read_text() if (root / "c.json").exists() else None}


@pytest.mark.parametrize("killed_after", range(1, 6))
def test_a_publish_killed_between_two_renames_is_finished_by_the_next_write(tmp_path, killed_after):
    """Three old outputs, three new ones: killed after any of the five renames before the last, the
    next staging in that folder finishes the publish from its journal, so the outputs are all new,
    never a mix, and nothing is left beside them."""
    import subprocess
    import sys

    for name in ("a", "b"):
        (tmp_path / name).mkdir()
        (tmp_path / name / "f.txt").write_text("old " + name)
    (tmp_path / "c.json").write_text("old c")
    env = {**os.environ, atomic.FAULT_ENV: str(killed_after)}
    result = subprocess.run([sys.executable, "-c", PUBLISHER, str(tmp_path)], env=env)
    assert result.returncode == 137  # killed inside the publish
    assert list(tmp_path.glob(".publish~*.json"))  # the journal survived the kill
    atomic.atomic_write_text(tmp_path / "unrelated.txt", "x")  # any later write in the folder recovers
    assert _outputs(tmp_path) == {"a": "new a", "b": "new b", "c": "new c"}
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a", "b", "c.json", "unrelated.txt"]


def test_a_failed_rename_puts_every_old_output_back(tmp_path, monkeypatch):
    for name in ("a", "b"):
        (tmp_path / name).mkdir()
        (tmp_path / name / "f.txt").write_text("old " + name)
    (tmp_path / "c.json").write_text("old c")
    real_replace, calls = os.replace, []

    def flaky(src, dst):
        calls.append(dst)
        if len(calls) == 5:
            raise OSError(28, "No space left on device")
        real_replace(src, dst)

    monkeypatch.setattr(atomic.os, "replace", flaky)
    with pytest.raises(OSError):
        with atomic.stage_outputs() as out:
            for name in ("a", "b"):
                (out.dir(tmp_path / name) / "f.txt").write_text("new " + name)
            out.write_text(tmp_path / "c.json", "new c")
    monkeypatch.setattr(atomic.os, "replace", real_replace)
    assert _outputs(tmp_path) == {"a": "old a", "b": "old b", "c": "old c"}
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a", "b", "c.json"]


def test_a_failed_publish_also_removes_outputs_that_had_no_old_copy(tmp_path, monkeypatch):
    (tmp_path / "a").mkdir()
    (tmp_path / "a" / "f.txt").write_text("old a")
    real_replace, calls = os.replace, []

    def flaky(src, dst):
        calls.append(dst)
        if len(calls) == 3:  # a moved aside, b (new) moved in, then a fails to move in
            raise OSError(5, "I/O error")
        real_replace(src, dst)

    monkeypatch.setattr(atomic.os, "replace", flaky)
    with pytest.raises(OSError):
        with atomic.stage_outputs() as out:
            (out.dir(tmp_path / "a") / "f.txt").write_text("new a")
            out.write_text(tmp_path / "b.json", "new b")
    monkeypatch.setattr(atomic.os, "replace", real_replace)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a"] and (tmp_path / "a" / "f.txt").read_text() == "old a"


def test_recovery_finishes_an_undo_and_never_acts_on_a_foreign_plan(tmp_path):
    (tmp_path / "a").mkdir()
    staged = tmp_path / ".tmp-a~x1"
    retired = tmp_path / ".old-a~x2"
    staged.mkdir()
    (staged / "f.txt").write_text("new")
    os.replace(tmp_path / "a", retired)  # killed while undoing: the old copy is still aside
    plan = [{"target": str(tmp_path / "a"), "staged": str(staged), "retired": str(retired), "had_old": True}]
    (tmp_path / ".publish~1.json").write_text(json.dumps({"pid": 0, "state": "back", "plan": plan}))
    outside = tmp_path.parent / f"{tmp_path.name}-victim"
    outside.mkdir(exist_ok=True)
    foreign = [{"target": str(outside), "staged": str(staged), "retired": str(outside), "had_old": True}]
    (tmp_path / ".publish~2.json").write_text(json.dumps({"pid": 0, "state": "forward", "plan": foreign}))
    (tmp_path / ".publish~3.json").write_text("[1]")
    assert atomic.recover_publishes(tmp_path) == 1
    assert (tmp_path / "a").is_dir() and not staged.exists() and not retired.exists()  # the undo finished
    assert outside.is_dir()  # a plan reaching outside its folder is never acted on
    assert sorted(p.name for p in tmp_path.glob(".publish~*")) == [".publish~2.json", ".publish~3.json"]


def test_recovery_moves_aside_a_target_put_back_after_the_kill(tmp_path):
    """Killed after the old output moved aside; a checkout then put an old copy back at the target."""
    staged, retired = tmp_path / ".tmp-a~s", tmp_path / ".old-a~r"
    for folder, text in ((staged, "new"), (retired, "old"), (tmp_path / "a", "checked out")):
        folder.mkdir()
        (folder / "f.txt").write_text(text)
    plan = [{"target": str(tmp_path / "a"), "staged": str(staged), "retired": str(retired), "had_old": True}]
    (tmp_path / ".publish~1.json").write_text(json.dumps({"pid": 0, "state": "forward", "plan": plan}))
    atomic.atomic_write_text(tmp_path / "other.txt", "x")
    assert (tmp_path / "a" / "f.txt").read_text() == "new" and not list(tmp_path.glob(".publish~*"))
