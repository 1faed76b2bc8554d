"""Outputs that are old or new, never half written: build each in a staging sibling, then swap it in.

A stage builds every output in a staging sibling (``.tmp-<name>~XXXX``) beside its target and
swaps them all in once every one is complete (:func:`stage_outputs`).

- An existing target and its staged copy trade places in one rename (Linux's RENAME_EXCHANGE), so a
  reader, or a kill, finds the old output or the new one. Where the filesystem cannot exchange, the
  old output moves aside (``.old-<name>~XXXX``) first; a kill between the two renames leaves the
  target absent, and the next staging of that name puts the old copy back.
- An error while swapping swaps back what was already swapped: the outputs are all old. After a kill
  each output is old or new. Under ``dvc repro``, which deletes a stage's outputs before running it
  and runs it again until its command finishes, that means: complete or absent.
- Nothing read from a file decides what moves or goes. Leftovers are found by their target's own
  name in its own folder, and one is touched only if this user owns it and no live process holds
  its lock (an ``flock`` its writer takes on it at creation and keeps until it is published).
- A target that is a symbolic link stays one: the output is published at the link's target.

New files and folders get the modes the umask gives, like any other file the user writes.
"""

from __future__ import annotations

import contextlib
import ctypes
import errno
import fcntl
import glob
import os
import shutil
import sys
import tempfile
from pathlib import Path
from typing import Callable, Iterator

from uwdepth.errors import UwdepthError
from uwdepth.textfiles import to_json

# '~' cannot occur in an ablation or scene name, so one output's staging siblings are never
# mistaken for another's (".tmp-lvw~" vs ".tmp-lvw_aug~").
STAGING, RETIRED = ".tmp-", ".old-"
MARK = "~"

# For tests: "<n>" ends the process right after the n-th rename of a publish, "pause:<n>" sleeps a
# minute there (for a test that kills from outside); UWDEPTH_NO_EXCHANGE=1 takes the two-rename path.
FAULT_ENV = "UWDEPTH_PUBLISH_FAULT"
NO_EXCHANGE_ENV = "UWDEPTH_NO_EXCHANGE"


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


def _published_at(target: str | Path) -> Path:
    """Where an output really goes: its absolute path, or a link's target (the link is kept)."""
    target = Path(os.path.abspath(target))
    return Path(os.path.realpath(target)) if target.is_symlink() else target


NO_LOCKS = -1  # what _lock gives where the filesystem has no flock (some network filesystems)


def _lock(path: Path, wait: bool) -> int | None:
    """An open descriptor holding an exclusive flock on ``path`` itself (never a link's target);
    NO_LOCKS where this filesystem cannot lock; None where a live process holds it, or it is a
    link or gone."""
    try:  # a file opened for writing, where it can be: network filesystems lock through write locks
        fd = os.open(path, (os.O_RDWR if os.path.isfile(path) else os.O_RDONLY) | os.O_NOFOLLOW | os.O_NONBLOCK)
    except OSError:
        try:
            fd = os.open(path, os.O_RDONLY | os.O_NOFOLLOW | os.O_NONBLOCK)
        except OSError:
            return None
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | (0 if wait else fcntl.LOCK_NB))
    except BlockingIOError:
        os.close(fd)
        return None
    except OSError:
        os.close(fd)
        return NO_LOCKS
    try:
        held, named = os.fstat(fd), os.stat(path, follow_symlinks=False)
        if (held.st_dev, held.st_ino) == (named.st_dev, named.st_ino):  # not removed before the lock
            return fd
    except OSError:
        pass
    os.close(fd)
    return None


def _unlock(fd: int | None) -> None:
    if fd is not None and fd >= 0:
        os.close(fd)


def _sibling(target: Path, prefix: str, make: Callable[[str, Path], str]) -> tuple[Path, int]:
    """A new entry beside ``target`` named ``<prefix><name>~XXXX``, made by ``make(prefix, folder)``
    and locked by this process; a name a cleaner removed before the lock was taken is replaced."""
    for _ in range(100):
        path = Path(make(f"{prefix}{target.name}{MARK}", target.parent))
        fd = _lock(path, wait=True)
        if fd is not None:
            _follow_umask(path)
            return path, fd
        _discard(path)  # where it is still there, never published: it is this process's own
    raise UwdepthError(f"{target}: could not create a staging copy beside it")


def _abandoned(path: Path) -> int | None:
    """A lock on a leftover that this user owns and no live process holds, else None."""
    fd = _lock(path, wait=False)
    if fd == NO_LOCKS:  # without locks a live writer's copy cannot be told from a dead one's: leave it
        print(f"warning: {path}: left by an earlier writer, or in use: this filesystem cannot tell (no file "
              "locks here); remove it yourself once no uwdepth command runs", file=sys.stderr)
        return None
    if fd is not None and os.fstat(fd).st_uid != os.geteuid():
        _unlock(fd)
        return None
    return fd


def _modified(path: Path) -> float:
    try:
        return path.lstat().st_mtime
    except OSError:  # removed meanwhile by another writer's tidying
        return 0.0


def clear_stale(target: str | Path) -> None:
    """Tidy what killed writers of ``target`` left beside it: an old copy moved aside goes back where
    the target is missing (a kill between the two renames of a swap); other leftovers are removed."""
    target = _published_at(target)
    if not target.parent.is_dir():
        return
    for prefix in (RETIRED, STAGING):
        stem = prefix + target.name + MARK
        leftovers = [p for p in target.parent.glob(f"{glob.escape(stem)}*") if MARK not in p.name[len(stem):]]
        for leftover in sorted(leftovers, key=_modified, reverse=True):  # not another output's (x~1)
            fd = _abandoned(leftover)
            if fd is None:
                continue
            try:
                if prefix == RETIRED and not os.path.lexists(target):
                    os.rename(leftover, target)
                    _fsync(target.parent)
                else:
                    _discard(leftover)
            finally:
                _unlock(fd)


def _make_dir(prefix: str, folder: Path) -> str:
    return tempfile.mkdtemp(prefix=prefix, dir=folder)


def _make_file(prefix: str, folder: Path) -> str:
    fd, name = tempfile.mkstemp(prefix=prefix, dir=folder)
    os.close(fd)
    return name


def _discard(path: Path) -> None:
    """Remove path. An old copy (.old-) is first renamed to a staging name (.tmp-): a kill while it is
    being removed then leaves a leftover to clear, never half an old output to put back."""
    if path.name.startswith(RETIRED) and os.path.lexists(path):
        doomed = path.with_name(STAGING + path.name[len(RETIRED):])
        try:
            os.rename(path, doomed)
            path = doomed
        except OSError:
            pass
    if path.is_dir() and not path.is_symlink():
        shutil.rmtree(path, ignore_errors=True)
    else:
        path.unlink(missing_ok=True)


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


_renames = 0  # renames of the publish in progress, for FAULT_ENV


def _rename(source: Path, destination: Path, exchange: bool = False) -> bool:
    """One rename (``exchange``: swap the two, returning False where the filesystem cannot)."""
    global _renames
    if exchange:
        if not _exchange(source, destination):
            return False
    else:
        os.rename(source, destination)
    _renames += 1
    plan = os.environ.get(FAULT_ENV, "")
    if plan.removeprefix("pause:") == str(_renames):
        if plan.startswith("pause:"):
            import time

            time.sleep(60)
        else:
            os._exit(137)
    return True


_RENAME_EXCHANGE = 2
try:
    _renameat2 = ctypes.CDLL(None, use_errno=True).renameat2
except (OSError, AttributeError):  # not Linux, or a C library without it
    _renameat2 = None


def _exchange(a: Path, b: Path) -> bool:
    """Swap two paths in one step; False where the platform or filesystem cannot."""
    if _renameat2 is None or os.environ.get(NO_EXCHANGE_ENV):
        return False
    at_cwd = -100
    if _renameat2(at_cwd, os.fsencode(a), at_cwd, os.fsencode(b), _RENAME_EXCHANGE) == 0:
        return True
    err = ctypes.get_errno()
    if err in (errno.EINVAL, errno.ENOSYS, errno.EOPNOTSUPP, errno.ENOTSUP, errno.EPERM):  # EPERM: some sandboxes
        return False
    raise OSError(err, os.strerror(err), str(a), None, str(b))


def _swap_in(staged: Path, target: Path) -> Path | None:
    """Put ``staged`` at ``target``; returns where the previous output now is (None: there was none)."""
    if not os.path.lexists(target):
        _rename(staged, target)
        return None
    if _rename(staged, target, exchange=True):
        return staged
    retired = target.parent / f"{RETIRED}{target.name}{MARK}{os.urandom(6).hex()}"
    _rename(target, retired)
    try:
        _rename(staged, target)
    except BaseException:
        os.rename(retired, target)
        raise
    return retired


def publish(moves: dict[Path, Path], vet_old: Callable[[Path, Path], None] | None = None) -> None:
    """Swap every staged path (value) in at its target (key, where it was staged beside it): all of
    them, or (on an error) none. Every staged copy is flushed to disk first, every target folder after.
    vet_old(target, old copy) may raise to refuse discarding what a target held: all go back."""
    global _renames
    moves = {Path(os.path.abspath(t)): Path(os.path.abspath(s)) for t, s in moves.items()}
    for staged in moves.values():
        _fsync_tree(staged)
    _renames, swapped, held = 0, [], []
    try:
        for target, staged in moves.items():
            if staged.parent != target.parent:
                raise ValueError(f"{staged} was not staged beside {target}")
            if os.path.islink(target):  # never swap through a link that appeared while the output was built
                raise UwdepthError(f"{target}: became a link while it was being written; nothing replaced")
            if os.path.lexists(target):
                held.append(_lock_old(target))  # so that no cleaner takes it once aside
            swapped.append((target, _swap_in(staged, target)))
        for folder in {t.parent for t in moves}:
            _fsync(folder)
        for target, previous in swapped:
            if vet_old is not None and previous is not None:
                vet_old(target, previous)
    except BaseException:
        for target, previous in reversed(swapped):
            if previous is None:
                _discard(target)
            else:
                _discard(_swap_in(previous, target))
        raise
    finally:
        for fd in held:
            _unlock(fd)
    for _, previous in swapped:
        if previous is not None:
            _discard(previous)


def _lock_old(target: Path) -> int | None:
    fd = _lock(target, wait=False)
    if fd is not None:
        return fd
    if os.access(target, os.R_OK, follow_symlinks=False):
        raise UwdepthError(f"{target}: another process is replacing it; try again when it is done")
    raise UwdepthError(f"{target}: cannot open it to replace it (permissions)")


class StagedOutputs:
    """The outputs of one stage, staged beside their targets and published together.

    ``dir(target)`` gives an empty staging folder, ``file(target)`` a staging file path;
    ``write_json`` and ``write_text`` stage small files. Nothing reaches a target until
    :func:`stage_outputs` publishes every staged output at the end of its block.
    """

    def __init__(self, vet_old: Callable[[Path, Path], None] | None = None) -> None:
        self._staged: dict[Path, Path] = {}
        self._locks: list[int] = []
        self._vet_old = vet_old

    def _claim(self, target: str | Path, make) -> Path:
        where = _published_at(target)
        if where in self._staged:
            raise ValueError(f"{target} is staged twice")
        where.parent.mkdir(parents=True, exist_ok=True)
        clear_stale(where)
        self._staged[where], fd = _sibling(where, STAGING, make)
        self._locks.append(fd)
        return self._staged[where]

    def dir(self, target: str | Path) -> Path:
        return self._claim(target, _make_dir)

    def file(self, target: str | Path) -> Path:
        return self._claim(target, _make_file)

    def write_text(self, target: str | Path, text: str) -> None:
        self.file(target).write_text(text)

    def write_json(self, target: str | Path, data) -> None:
        self.write_text(target, to_json(data))

    def publish(self) -> None:
        try:
            publish(self._staged, self._vet_old)
        except BaseException:
            self.discard()
            raise
        self._staged.clear()
        self._unlock()

    def discard(self) -> None:
        for staged in self._staged.values():
            _discard(staged)
        self._staged.clear()
        self._unlock()

    def _unlock(self) -> None:
        for fd in self._locks:
            _unlock(fd)
        self._locks.clear()


class ScratchOutputs(StagedOutputs):
    """StagedOutputs that publish nothing: every output is staged in a private temporary folder
    and removed at the end (a DDP rank other than 0 runs the stage's code without writing it)."""

    def __init__(self) -> None:
        super().__init__()
        self._root = Path(tempfile.mkdtemp(prefix="uwdepth-scratch-"))

    def _claim(self, target: str | Path, make) -> Path:
        if target in self._staged:
            raise ValueError(f"{target} is staged twice")
        self._staged[target] = Path(make(f"{Path(target).name}{MARK}", self._root))
        return self._staged[target]

    def publish(self) -> None:
        self.discard()

    def discard(self) -> None:
        shutil.rmtree(self._root, ignore_errors=True)
        self._staged.clear()


@contextlib.contextmanager
def scratch_outputs() -> Iterator[ScratchOutputs]:
    """stage_outputs' counterpart whose outputs are all thrown away, whether the block succeeds or not."""
    outputs = ScratchOutputs()
    try:
        yield outputs
    finally:
        outputs.discard()


@contextlib.contextmanager
def stage_outputs(vet_old: Callable[[Path, Path], None] | None = None) -> Iterator[StagedOutputs]:
    """Stage outputs inside the block; publish all of them if it succeeds, discard all if not
    (vet_old: see :func:`publish`)."""
    outputs = StagedOutputs(vet_old)
    try:
        yield outputs
    except BaseException:
        outputs.discard()
        raise
    outputs.publish()


@contextlib.contextmanager
def atomic_dir(target: str | Path) -> Iterator[Path]:
    """Yield an empty staging folder that replaces ``target`` only if the block succeeds."""
    with stage_outputs() as outputs:
        yield outputs.dir(target)


def atomic_write_with(path: str | Path, write: Callable[[Path], object]) -> None:
    """Call ``write(staging_path)``, then swap the staging file in at ``path``."""
    with stage_outputs() as outputs:
        write(outputs.file(path))


def atomic_write_bytes(path: str | Path, data: bytes) -> None:
    """Write ``data`` to ``path`` through a staging sibling and a rename."""
    atomic_write_with(path, lambda tmp: tmp.write_bytes(data))


def atomic_write_text(path: str | Path, text: str) -> None:
    atomic_write_bytes(path, text.encode())


def atomic_write_json(path: str | Path, data) -> None:
    atomic_write_text(path, to_json(data))
