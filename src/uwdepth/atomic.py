"""Outputs that are complete or absent: write into staging siblings, then rename into place.

A stage builds every output in a staging sibling (``.tmp-<name>~XXXX``) and publishes them
only once all of them are complete (:func:`stage_outputs`). A killed stage therefore leaves
no half-written output; the staging siblings it leaves behind are removed the next time an
output of that name is written, and ``.dvcignore`` keeps DVC from hashing them meanwhile.
New files and folders get the modes the umask gives, like any other file the user writes.
"""

from __future__ import annotations

import contextlib
import glob
import json
import math
import os
import shutil
import tempfile
from pathlib import Path
from typing import Callable, Iterator

from uwdepth.errors import UwdepthError

# '~' cannot occur in an ablation or scene name, so one output's staging siblings are never
# mistaken for another's (".tmp-lvw~" vs ".tmp-lvw_aug~").
STAGING, RETIRED = ".tmp-", ".old-"
MARK = "~"


# A kill between two renames of one publish, for tests: "<n>" ends the process after the n-th
# rename, "pause:<n>" sleeps a minute there (for a test that kills from outside).
FAULT_ENV = "UWDEPTH_PUBLISH_FAULT"
JOURNAL = ".publish"  # <folder>/.publish~<hex>.json: what a publish in progress moves where


def _read_umask() -> int:
    """The process umask, read once: from /proc where Linux shows it, else by setting it and putting
    it straight back (at import, before any thread of ours could race with it)."""
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("Umask:"):
                return int(line.split()[1], 8)
    except (OSError, ValueError):
        pass
    mask = os.umask(0)
    os.umask(mask)
    return mask


UMASK = _read_umask()


def _follow_umask(path: Path) -> None:
    """mkdtemp and mkstemp create 0700/0600; give staged outputs the modes of ordinary files."""
    os.chmod(path, (0o777 if path.is_dir() else 0o666) & ~UMASK)


def clear_stale(target: str | Path) -> None:
    """Remove what a killed writer of ``target`` left beside it (staging and retired copies)."""
    target = Path(target)
    if not target.parent.is_dir():
        return
    for prefix in (STAGING, RETIRED):
        for leftover in target.parent.glob(f"{glob.escape(prefix + target.name + MARK)}*"):
            if leftover.is_dir() and not leftover.is_symlink():
                shutil.rmtree(leftover, ignore_errors=True)
            else:
                leftover.unlink(missing_ok=True)


def _staging_dir(target: Path) -> Path:
    target.parent.mkdir(parents=True, exist_ok=True)
    recover_publishes(target.parent)  # before clear_stale: a killed publish's staged copies are its new outputs
    clear_stale(target)
    tmp = Path(tempfile.mkdtemp(prefix=f"{STAGING}{target.name}{MARK}", dir=target.parent))
    _follow_umask(tmp)
    return tmp


def _staging_file(target: Path) -> Path:
    target.parent.mkdir(parents=True, exist_ok=True)
    recover_publishes(target.parent)
    clear_stale(target)
    fd, tmp = tempfile.mkstemp(prefix=f"{STAGING}{target.name}{MARK}", dir=target.parent)
    os.close(fd)
    _follow_umask(Path(tmp))
    return Path(tmp)


def _discard(path: Path) -> None:
    if path.is_dir() and not path.is_symlink():
        shutil.rmtree(path, ignore_errors=True)
    else:
        path.unlink(missing_ok=True)


def replace_dir(new: Path, target: Path) -> None:
    """Move folder ``new`` to ``target``, removing what was there only once ``new`` is in place."""
    publish({target: new})


def _fsync(path: Path) -> None:
    """Flush a file, or a folder's entries, to disk."""
    fd = os.open(path, os.O_RDONLY | (os.O_DIRECTORY if path.is_dir() else 0))
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def _fsync_tree(path: Path) -> None:
    if path.is_dir() and not path.is_symlink():
        for root, _, files in os.walk(path):
            for name in files:
                if not os.path.islink(os.path.join(root, name)):
                    _fsync(Path(root) / name)
            _fsync(Path(root))
    elif path.exists() and not path.is_symlink():
        _fsync(path)


def _fault(done: int) -> None:
    plan = os.environ.get(FAULT_ENV, "")
    if plan.removeprefix("pause:") == str(done):
        if plan.startswith("pause:"):
            import time

            time.sleep(60)
        else:
            os._exit(137)


def _journal_home(targets: list[Path]) -> Path:
    """Where a publish's journal goes: the deepest folder holding every target, so that every
    path of the plan lies inside it (recovery refuses a plan reaching outside its folder)."""
    return Path(os.path.commonpath([str(t.parent.absolute()) for t in targets]))


def publish(moves: dict[Path, Path]) -> None:
    """Move every staged path (value) onto its target (key), all or nothing, durably.

    A journal in the folder holding every target records the plan first; then every existing
    target moves aside (``.old-``) and every staged copy moves in. That is the point of no return:
    the journal goes, then the old copies. An error before it puts the old copies back (the
    journal says so first, in case that is killed too); a kill leaves the journal, from which the
    next staging of an output in or below its folder finishes the publish (:func:`recover_publishes`)."""
    moves = {Path(t).absolute(): Path(s).absolute() for t, s in moves.items()}
    if not moves:
        return
    for staged in moves.values():
        _fsync_tree(staged)
    plan = [{"target": str(t), "staged": str(s), "retired": str(_retired_name(t)), "had_old": os.path.lexists(t)}
            for t, s in moves.items()]
    journal = _write_journal(_journal_home(list(moves)), {"pid": os.getpid(), "state": "forward", "plan": plan})
    try:
        _move_in(plan)
    except BaseException:
        _write_journal_at(journal, {"pid": os.getpid(), "state": "back", "plan": plan})
        _roll_back(plan)
        journal.unlink(missing_ok=True)
        raise
    for folder in {Path(e["target"]).parent for e in plan}:
        _fsync(folder)
    journal.unlink(missing_ok=True)
    for entry in plan:  # past the point of no return: a failure here only leaves an .old- copy behind
        _discard(Path(entry["retired"]))


def _write_journal(folder: Path, content: dict) -> Path:
    fd, name = tempfile.mkstemp(prefix=f"{JOURNAL}{MARK}", suffix=".json", dir=folder)
    os.close(fd)
    return _write_journal_at(Path(name), content)


def _write_journal_at(path: Path, content: dict) -> Path:
    path.write_text(json.dumps(content))
    _fsync(path)
    return path


def _retired_name(target: Path) -> Path:
    return target.parent / f"{RETIRED}{target.name}{MARK}{os.urandom(4).hex()}"


def _move_in(plan: list[dict]) -> None:
    """Carry a plan out from wherever it stopped (each step is skipped once done): every old
    output aside, then every staged copy in."""
    renames = 0
    for entry in plan:
        target, staged, retired = (Path(entry[k]) for k in ("target", "staged", "retired"))
        if os.path.lexists(staged) and os.path.lexists(target) and not os.path.lexists(retired):
            os.replace(target, retired)
            renames += 1
            _fault(renames)
    for entry in plan:
        target, staged = Path(entry["target"]), Path(entry["staged"])
        if os.path.lexists(staged):
            if os.path.lexists(target):  # put back from outside the plan (a checkout) after the kill
                os.replace(target, _retired_name(target))
            os.replace(staged, target)
            renames += 1
            _fault(renames)


def _roll_back(plan: list[dict]) -> None:
    """Undo a plan that failed before its point of no return: new outputs back out (also those
    that had no old copy), old outputs back in place."""
    for entry in reversed(plan):
        target, staged, retired = (Path(entry[k]) for k in ("target", "staged", "retired"))
        moved_in = os.path.lexists(target) and not os.path.lexists(staged) and (
            os.path.lexists(retired) or not entry.get("had_old", True))
        if moved_in:
            os.replace(target, staged)
        if os.path.lexists(retired) and not os.path.lexists(target):
            os.replace(retired, target)
        _discard(staged)


def _read_plan(journal: Path) -> dict | None:
    """A journal's content if it is a plan whose every path is an output, a staged or a retired
    sibling inside the journal's folder; None otherwise (left alone, never acted on)."""
    try:
        content = json.loads(journal.read_text())
        plan = content["plan"]
        home = journal.parent.absolute()
        for entry in plan:
            target, staged, retired = (Path(entry[k]) for k in ("target", "staged", "retired"))
            if home != target.parent and home not in target.parents:
                return None
            for sibling, prefix in ((staged, STAGING), (retired, RETIRED)):
                if sibling.parent != target.parent or not sibling.name.startswith(prefix + target.name + MARK):
                    return None
        return content
    except (OSError, ValueError, KeyError, TypeError):
        return None


def _alive(pid) -> bool:
    if not isinstance(pid, int) or pid <= 0 or pid == os.getpid():
        return False
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except OSError:
        return True  # another user's process
    return True


def recover_publishes(folder: Path) -> int:
    """Finish (or, where it was being undone, undo) every publish a killed process left journalled
    in folder or in a folder above it up to the working folder. Journals of a process still
    running are left to it. Returns how many were recovered."""
    folder = Path(folder).absolute()
    cwd = Path.cwd().absolute()
    homes = [folder, *(p for p in folder.parents if p == cwd or cwd in p.parents)] if cwd in (folder, *folder.parents) \
        else [folder]
    recovered = 0
    for home in homes:
        for journal in sorted(home.glob(f"{glob.escape(JOURNAL + MARK)}*.json")) if home.is_dir() else []:
            content = _read_plan(journal)
            if content is None or _alive(content.get("pid")):
                continue
            if content.get("state") == "back":
                _roll_back(content["plan"])
            else:
                _move_in(content["plan"])
            journal.unlink(missing_ok=True)
            for entry in content["plan"]:
                _discard(Path(entry["retired"]))
            recovered += 1
    return recovered


class StagedOutputs:
    """The outputs of one stage, staged beside their targets and published together.

    ``dir(target)`` gives an empty staging folder, ``file(target)`` a staging file path;
    ``write_json`` and ``write_text`` stage small files. Nothing reaches a target until
    :func:`stage_outputs` publishes every staged output at the end of its block.
    """

    def __init__(self) -> None:
        self._staged: dict[Path, Path] = {}

    def _claim(self, target: str | Path, staging) -> Path:
        target = Path(target)
        if target in self._staged:
            raise ValueError(f"{target} is staged twice")
        self._staged[target] = staging(target)
        return self._staged[target]

    def dir(self, target: str | Path) -> Path:
        return self._claim(target, _staging_dir)

    def file(self, target: str | Path) -> Path:
        return self._claim(target, _staging_file)

    def write_text(self, target: str | Path, text: str) -> None:
        self.file(target).write_text(text)

    def write_json(self, target: str | Path, data) -> None:
        self.write_text(target, to_json(data))

    def publish(self) -> None:
        publish(self._staged)
        self._staged.clear()

    def discard(self) -> None:
        for staged in self._staged.values():
            _discard(staged)
        self._staged.clear()


@contextlib.contextmanager
def stage_outputs() -> Iterator[StagedOutputs]:
    """Stage outputs inside the block; publish all of them if it succeeds, discard all if not."""
    outputs = StagedOutputs()
    try:
        yield outputs
    except BaseException:
        outputs.discard()
        raise
    outputs.publish()


# Written into every folder a uwdepth command hands the user (predict/evaluate/export --out): the
# one kind of existing folder such a command may replace.
OUTPUT_MARKER = ".uwdepth-output"


def check_user_output(out: str | Path, inputs: tuple[str | Path, ...] = ()) -> Path:
    """Refuse (UwdepthError, nothing touched) an --out that replacing would destroy what uwdepth
    did not write: an existing file, the working folder, the filesystem root, the home folder or a
    folder above any of them, a folder holding any input, or an existing folder without the
    marker an earlier uwdepth command left there. Returns out."""
    out = Path(out)
    where = out.expanduser().absolute()
    real = where.resolve()
    if where.is_symlink() or (where.exists() and not where.is_dir()):
        raise UwdepthError(f"--out {out}: an existing file or link; name a new folder")
    protected = {Path.cwd().resolve(), Path(real.anchor)}
    try:
        protected.add(Path.home().resolve())
    except (RuntimeError, KeyError):  # no HOME and no passwd entry (a container's arbitrary user)
        pass
    if any(real == p or real in p.parents for p in protected):
        raise UwdepthError(f"--out {out}: the working folder, the home folder, the root or a folder above them; "
                           "name a new folder")
    for source in inputs:
        path = Path(source).expanduser().resolve()
        if real == path or real in path.parents:
            raise UwdepthError(f"--out {out}: holds the input {source}; name a new folder")
    if where.is_dir() and not (where / OUTPUT_MARKER).is_file():
        raise UwdepthError(f"--out {out}: an existing folder that no uwdepth command wrote (no {OUTPUT_MARKER}); "
                           "name a new folder or remove it yourself")
    return out


@contextlib.contextmanager
def user_output(out: str | Path, inputs: tuple[str | Path, ...], command: str) -> Iterator[Path]:
    """A staging folder for a command's --out, checked by :func:`check_user_output` first: it
    replaces out only if the block succeeds, marked as uwdepth's."""
    target = check_user_output(out, inputs)
    with stage_outputs() as outputs:
        folder = outputs.dir(Path(target).expanduser())
        (folder / OUTPUT_MARKER).write_text(to_json({"written_by": f"uwdepth {command}"}))
        yield folder
        check_user_output(out, inputs)  # again: something may have appeared at --out during a long run


@contextlib.contextmanager
def atomic_dir(target: str | Path) -> Iterator[Path]:
    """Yield an empty staging folder that replaces ``target`` only if the block succeeds."""
    with stage_outputs() as outputs:
        yield outputs.dir(target)


def atomic_write_with(path: str | Path, write: Callable[[Path], object]) -> None:
    """Call ``write(staging_path)``, then rename the staging file onto ``path``."""
    path = Path(path)
    tmp = _staging_file(path)
    try:
        write(tmp)
        _fsync(tmp)
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def atomic_write_bytes(path: str | Path, data: bytes) -> None:
    """Write ``data`` to ``path`` through a staging sibling and a rename."""
    atomic_write_with(path, lambda tmp: tmp.write_bytes(data))


def atomic_write_text(path: str | Path, text: str) -> None:
    atomic_write_bytes(path, text.encode())


def _finite(value):
    """JSON has no NaN or infinity: write them as null."""
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, dict):
        return {k: _finite(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_finite(v) for v in value]
    return value


def to_json(data) -> str:
    """Valid JSON text (NaN and infinity become null), indented, with a final newline."""
    return json.dumps(_finite(data), indent=2, allow_nan=False) + "\n"


def atomic_write_json(path: str | Path, data) -> None:
    atomic_write_text(path, to_json(data))
