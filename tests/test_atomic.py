"""Outputs old or new: staged siblings swapped in together, a kill at any rename, leftovers put back or
cleared only when abandoned and ours, links kept, planted files never acted on, umask modes, valid JSON."""

import json
import os
import stat
import subprocess
import sys
import time
from pathlib import Path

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


def _killed_writer(target: Path, old: bool = False) -> Path:
    """The staging folder a writer of target left when it was killed (its lock gone with it)."""
    folder, fd = atomic._make_staging(atomic.resolve_target(target))
    (folder / atomic.NEW).mkdir()
    (folder / atomic.NEW / "frames.npy").write_bytes(b"half a file")
    if old:
        (folder / atomic.OLD).mkdir()
        (folder / atomic.OLD / "f.txt").write_text("old")
    os.close(fd)
    return folder


def test_stale_staging_folders_of_a_killed_writer_are_removed_next_time(tmp_path):
    _killed_writer(tmp_path / "cache")
    _killed_writer(tmp_path / "metrics.json")
    (tmp_path / ".tmp-cache~empty").mkdir()  # killed before its marker: empty, nothing to lose
    _killed_writer(tmp_path / "cache_other")  # another output's folder stays
    with atomic.atomic_dir(tmp_path / "cache") as out:
        (out / "manifest.json").write_text("{}")
    atomic.atomic_write_json(tmp_path / "metrics.json", {})
    assert sorted(p.name for p in tmp_path.iterdir() if not p.name.startswith(".tmp-cache_other~")) == \
        ["cache", "metrics.json"]
    assert len(list(tmp_path.glob(".tmp-cache_other~*"))) == 1


def test_a_lookalike_of_a_staging_folder_is_never_deleted(tmp_path, capsys):
    """Named like a staging folder, but holding no marker that verifies: the user's, left alone."""
    mine = tmp_path / ".tmp-out1~mine"
    mine.mkdir()
    (mine / "notes.txt").write_text("mine")
    forged = _killed_writer(tmp_path / "out1")
    (forged / atomic.STAGING_MARKER).write_text('{"output": "out1", "token": "0000"}')  # not its folder's token
    (forged / atomic.OLD).mkdir()
    with atomic.atomic_dir(tmp_path / "out1") as out:
        (out / "f").write_text("new")
    assert (mine / "notes.txt").read_text() == "mine" and forged.exists()
    err = capsys.readouterr().err
    assert f"{mine}: named like a staging folder of out1, but has no .uwdepth-staging; left alone" in err
    assert "is not one uwdepth wrote for out1" in err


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


def _old_outputs(root):
    for name in ("a", "b"):
        (root / name).mkdir()
        (root / name / "f.txt").write_text("old " + name)
    (root / "c.json").write_text("old c")


def _outputs(root):
    return {"a": (root / "a" / "f.txt").read_text() if (root / "a").exists() else None,
            "b": (root / "b" / "f.txt").read_text() if (root / "b").exists() else None,
            "c": (root / "c.json").read_text() if (root / "c.json").exists() else None}




KILLS = [(True, n) for n in range(1, 4)] + [(False, n) for n in range(1, 7)]  # 3 exchanges, or 6 renames


def _fault_env(root: Path, **extra) -> dict:
    return {**os.environ, atomic.FAULT_ROOT_ENV: str(root), **extra}


@pytest.mark.parametrize("exchange, killed_after", KILLS)
def test_a_publish_killed_at_any_rename_leaves_each_output_old_or_new(tmp_path, exchange, killed_after):
    """Three old outputs, three new ones, killed after any rename: with an exchange every output is old
    or new at once; with two renames an output may be missing until the next staging of its name puts
    the old copy back. Either way nothing half written is ever seen and nothing is left beside them."""
    _old_outputs(tmp_path)
    env = _fault_env(tmp_path, **{atomic.FAULT_ENV: str(killed_after)})
    env.pop(atomic.NO_EXCHANGE_ENV, None) if exchange else env.update({atomic.NO_EXCHANGE_ENV: "1"})
    result = subprocess.run([sys.executable, "-c", PUBLISHER, str(tmp_path)], env=env)
    assert result.returncode == 137
    seen = _outputs(tmp_path)
    assert all(v in (None, f"old {k}", f"new {k}") for k, v in seen.items()), seen
    if exchange:
        assert None not in seen.values()
    for name in ("a", "b", "c.json"):
        atomic.clear_stale(tmp_path / name)  # what the next staging of that output does first
    seen = _outputs(tmp_path)
    assert all(v in (f"old {k}", f"new {k}") for k, v in seen.items()), seen
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a", "b", "c.json"]


@pytest.mark.parametrize("exchange, fails_at", [(True, n) for n in (1, 2, 3)] + [(False, n) for n in range(1, 6)])
def test_a_failed_rename_puts_every_old_output_back(tmp_path, monkeypatch, exchange, fails_at):
    """An error at the n-th rename (a full disk, say), also between the two renames of one swap, swaps
    back the outputs already in: all old, nothing left beside them."""
    if not exchange:
        monkeypatch.setenv(atomic.NO_EXCHANGE_ENV, "1")
    (tmp_path / "a").mkdir()
    (tmp_path / "a" / "f.txt").write_text("old a")
    (tmp_path / "c.json").write_text("old c")  # b has no old copy: it must not stay behind either
    real, calls = atomic._rename, []

    def flaky(source, destination, target, exchange=False):
        calls.append(destination)
        if len(calls) == fails_at:
            raise OSError(28, "No space left on device")
        return real(source, destination, target, exchange)

    monkeypatch.setattr(atomic, "_rename", flaky)
    with pytest.raises(atomic.UwdepthError, match=r"cannot publish it \(No space left on device\); nothing was replaced"):
        with atomic.stage_outputs() as out:
            (out.dir(tmp_path / "a") / "f.txt").write_text("new a")
            out.write_text(tmp_path / "b.json", "new b")
            out.write_text(tmp_path / "c.json", "new c")
    assert (tmp_path / "a" / "f.txt").read_text() == "old a" and (tmp_path / "c.json").read_text() == "old c"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a", "c.json"]


def test_an_output_that_becomes_a_link_while_it_is_built_is_not_replaced(tmp_path):
    home = tmp_path / "home" / "important"
    home.mkdir(parents=True)
    (home / "thesis.tex").write_text("mine")
    with pytest.raises(atomic.UwdepthError, match="became a link"):
        with atomic.stage_outputs() as out:
            (out.dir(tmp_path / "shared") / "depth.png").write_text("x")
            (tmp_path / "shared").symlink_to(home)  # planted between the checks and the swap
    assert [p.name for p in home.iterdir()] == ["thesis.tex"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["home", "shared"]


def test_a_half_removed_old_copy_is_never_put_back(tmp_path, monkeypatch):
    """An old copy is renamed to trash before it is removed: a kill during the removal leaves a
    leftover to clear, never half an old output that the next write would restore."""
    folder = _killed_writer(tmp_path / "out", old=True)
    calls = []

    def killed(path, ignore_errors=False):
        calls.append(Path(path).name)
        raise KeyboardInterrupt  # as if killed mid-removal

    monkeypatch.setattr(atomic.shutil, "rmtree", killed)
    with pytest.raises(KeyboardInterrupt):
        atomic._remove_staging(folder)
    monkeypatch.undo()
    assert calls == [atomic.TRASH] and (folder / atomic.STAGING_MARKER).exists()
    atomic.clear_stale(tmp_path / "out")
    assert not (tmp_path / "out").exists() and list(tmp_path.iterdir()) == []


def test_an_old_copy_moved_aside_by_a_killed_writer_goes_back(tmp_path):
    folder = _killed_writer(tmp_path / "out", old=True)  # killed between the two renames: no out
    atomic.clear_stale(tmp_path / "out")
    assert (tmp_path / "out" / "f.txt").read_text() == "old" and not folder.exists()


def test_where_the_filesystem_has_no_locks_leftovers_stay_and_say_so(tmp_path, monkeypatch, capsys):
    folder = _killed_writer(tmp_path / "out")

    def no_locks(fd, operation):
        raise OSError(9, "Bad file descriptor")  # NFS without write access to a folder's descriptor

    monkeypatch.setattr(atomic.fcntl, "flock", no_locks)
    atomic.clear_stale(tmp_path / "out")
    assert folder.exists()
    assert "cannot tell (no file locks here)" in capsys.readouterr().err


def test_another_outputs_leftovers_with_a_tilde_in_its_name_are_left_alone(tmp_path):
    leftover = _killed_writer(tmp_path / "x~1", old=True)  # a leftover of the output named x~1
    atomic.clear_stale(tmp_path / "x")
    assert not (tmp_path / "x").exists() and leftover.exists()


STAGER = """
import sys, time
from pathlib import Path
from uwdepth import atomic
with atomic.stage_outputs() as out:
    (out.dir(Path(sys.argv[1])) / "f.txt").write_text(sys.argv[2])
    print("staged", flush=True)
    time.sleep(float(sys.argv[3]))
"""


def _stager(target, text, seconds):
    proc = subprocess.Popen([sys.executable, "-c", STAGER, str(target), text, str(seconds)], stdout=subprocess.PIPE,
                            text=True)
    assert proc.stdout.readline().strip() == "staged"
    return proc


def test_a_live_writers_staging_is_never_cleared_and_a_dead_ones_is(tmp_path):
    """Liveness is the writer's lock on its staging copy, not a pid: while it runs, a second writer of
    the same output leaves its copy alone; once it is killed, the copy goes."""
    target = tmp_path / "models"
    first = _stager(target, "first", 60)
    atomic.clear_stale(target)
    staged = list(tmp_path.glob(".tmp-models~*"))
    assert len(staged) == 1 and (staged[0] / atomic.NEW / "f.txt").read_text() == "first"
    first.kill()
    first.wait()
    with atomic.atomic_dir(target) as out:
        (out / "f.txt").write_text("second")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["models"]
    assert (target / "f.txt").read_text() == "second"


def test_two_processes_publishing_into_one_folder_keep_each_others_outputs(tmp_path):
    """Rows trained side by side publish into one folder; each output ends complete, nothing left over."""
    procs = [_stager(tmp_path / name, name, 1.0) for name in ("baseline", "lvw", "lvw_aug")]
    for name in ("baseline", "lvw"):  # more writes of other outputs meanwhile
        atomic.atomic_write_text(tmp_path / f"{name}.json", "{}")
    assert all(p.wait() == 0 for p in procs)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["baseline", "baseline.json", "lvw", "lvw.json", "lvw_aug"]
    assert all((tmp_path / n / "f.txt").read_text() == n for n in ("baseline", "lvw", "lvw_aug"))


def test_two_writers_of_one_output_leave_one_of_theirs_whole(tmp_path):
    target = tmp_path / "models"
    procs = [_stager(target, name, 0.5) for name in ("first", "second")]
    assert all(p.wait() == 0 for p in procs)
    assert (target / "f.txt").read_text() in ("first", "second")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["models"]


def test_a_linked_output_keeps_its_link_and_is_published_at_its_target(tmp_path):
    ssd = tmp_path / "ssd" / "cache"
    ssd.mkdir(parents=True)
    (ssd / "old.npy").write_text("old")
    (tmp_path / "data").mkdir()
    (tmp_path / "data" / "cache").symlink_to(ssd)
    with atomic.atomic_dir(tmp_path / "data" / "cache") as out:
        (out / "new.npy").write_text("new")
    assert (tmp_path / "data" / "cache").is_symlink() and os.readlink(tmp_path / "data" / "cache") == str(ssd)
    assert [p.name for p in ssd.iterdir()] == ["new.npy"]
    assert sorted(p.name for p in (tmp_path / "ssd").iterdir()) == ["cache"]


def test_planted_journals_and_leftovers_are_never_acted_on(tmp_path):
    """What another user, or a file, could plant beside an output: journals naming paths outside the
    folder or with a huge pid, a FIFO, a link to /dev/zero, leftovers that are links out of the folder.
    A publish there reads none of them and touches nothing outside its own output."""
    victim = tmp_path / "victim"
    (victim / "keep").mkdir(parents=True)
    (victim / "keep" / "f").write_text("mine")
    out = tmp_path / "project" / "out"
    out.mkdir(parents=True)
    plan = [{"target": str(out / ".." / ".." / "victim" / "keep"), "staged": str(out / ".tmp-keep~x"),
             "retired": str(out / ".old-keep~x"), "had_old": False}]
    for folder in (out, out.parent):
        (folder / ".publish~a.json").write_text(json.dumps({"pid": 2 ** 80, "state": "back", "plan": plan}))
        (folder / ".publish~b.json").write_text(json.dumps({"pid": 0, "state": "back", "plan": plan}))
        os.mkfifo(folder / ".publish~fifo.json")
        (folder / ".publish~zero.json").symlink_to("/dev/zero")
    (out.parent / ".tmp-out~link").symlink_to(victim)
    (out.parent / ".old-out~link").symlink_to(victim / "keep")  # with out missing, a followed link would be restored
    os.mkfifo(out.parent / ".tmp-out~fifo")
    for entry in out.iterdir():
        entry.unlink()
    out.rmdir()
    started = time.monotonic()
    with atomic.atomic_dir(out) as staged:
        (staged / "f.txt").write_text("new")
    assert not out.is_symlink()
    atomic.atomic_write_text(out / "keep", "x")
    assert time.monotonic() - started < 10
    assert (victim / "keep" / "f").read_text() == "mine" and (out / "f.txt").read_text() == "new"
    assert (out.parent / ".tmp-out~fifo").exists()  # not a folder uwdepth made: never removed


@pytest.mark.skipif(os.geteuid() != 0, reason="planting another user's file needs root")
def test_another_users_leftover_is_left_alone(tmp_path):
    planted = _killed_writer(tmp_path / "models", old=True)
    (planted / "f").write_text("theirs")
    os.chown(planted, 12345, 12345)
    with atomic.atomic_dir(tmp_path / "models") as out:
        (out / "f").write_text("ours")
    assert (planted / "f").read_text() == "theirs" and (tmp_path / "models" / "f").read_text() == "ours"


def test_a_staging_marker_is_never_seen_unlocked_or_unwritten(tmp_path):
    """A writer locks and writes its marker under another name, then renames it: a cleaner looking at
    the folder at any moment finds no marker, or a locked one. One killed before the rename leaves a
    folder holding only that file, which the next writer removes."""
    folder, fd = atomic._make_staging(atomic.resolve_target(tmp_path / "out"))
    try:
        assert sorted(p.name for p in folder.iterdir()) == [atomic.STAGING_MARKER]
        assert atomic._claim_leftover(folder, tmp_path / "out") is None and folder.exists()  # live: left alone
    finally:
        os.close(fd)
    killed = tmp_path / ".tmp-out~0123456789abcdef"
    killed.mkdir()
    (killed / atomic.UNFINISHED_MARKER).write_text("")
    atomic.clear_stale(tmp_path / "out")
    assert not killed.exists() and not folder.exists()


def test_an_output_below_a_file_is_one_line(tmp_path):
    (tmp_path / "afile").write_text("x")
    with pytest.raises(atomic.UwdepthError, match="cannot create this folder for x"):
        atomic.atomic_write_text(tmp_path / "afile" / "x", "y")
