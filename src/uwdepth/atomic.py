"""Outputs that are old or new, never half written, and leftovers removed only when they prove they are ours.

Every output is resolved once (:func:`resolve_target`); that path is used for every check and rename.
It is built in a staging folder beside it, ``.tmp-<name>~<token>/``: a locked marker first
(``.uwdepth-staging``: the output's name and the folder's token), then the output, ``new``.
:func:`stage_outputs` swaps every output of a stage in once all are complete: ``new`` and the target
trade places in one rename (Linux's RENAME_EXCHANGE), or, where the filesystem cannot, the target
first moves into the staging folder as ``old``, which the next writer puts back if a kill left the
target missing. An error swaps back what was swapped. A leftover is removed (or its ``old`` put back)
only if this user owns it, its marker names that output and the folder's token, and no live
process holds the marker's lock; anything else is left alone with a warning. A target that is a
symbolic link stays one: the output is published at the link's target. docs/faults.md says what
this promises under ``dvc repro`` and alone.
"""

from __future__ import annotations

import contextlib
import ctypes
import errno
import fcntl
import glob
import json
import os
import secrets
import shutil
import sys
import tempfile
from pathlib import Path
from stat import S_ISREG
from typing import Callable, Iterator

from uwdepth.errors import UwdepthError
from uwdepth.textfiles import to_json

# '~' cannot occur in an ablation or scene name, so one output's staging folders are never mistaken
# for another's (".tmp-lvw~" vs ".tmp-lvw_aug~").
STAGING, MARK = ".tmp-", "~"
STAGING_MARKER = ".uwdepth-staging"
UNFINISHED_MARKER = STAGING_MARKER + ".new"  # locked and written under this name, then renamed
NEW, OLD, TRASH = "new", "old", "trash"  # inside a staging folder

# For tests: "<n>" ends the process right after the n-th rename of a publish. It acts only on outputs
# inside the folder that FAULT_ROOT_ENV names, so a stray variable in a user's environment does nothing.
# UWDEPTH_NO_EXCHANGE=1 takes the two-rename path (safe anywhere: what filesystems without exchange get).
FAULT_ENV, FAULT_ROOT_ENV = "UWDEPTH_PUBLISH_FAULT", "UWDEPTH_PUBLISH_FAULT_ROOT"
NO_EXCHANGE_ENV = "UWDEPTH_NO_EXCHANGE"


def resolve_target(target: str | Path) -> Path:
    """The one path every check and rename of an output uses: its folder as the OS resolves it, plus
    its own name; a target that is itself a link gives the link's target (the link stays)."""
    path = Path(target).expanduser()
    path = path if path.is_absolute() else Path.cwd() / path
    if path.name in ("", ".", ".."):
        raise UwdepthError(f"{target}: an output must be named by a file or folder name, not '{path.name or '/'}'")
    where = Path(os.path.realpath(path.parent)) / path.name
    return Path(os.path.realpath(where)) if where.is_symlink() else where


def _warn(message: str) -> None:
    print(f"warning: {message}", file=sys.stderr)


# ---------------------------------------------------------------- staging folders and their markers
def _marker_text(where: Path, token: str) -> str:
    return json.dumps({"output": where.name, "token": token})


def _make_staging(where: Path) -> tuple[Path, int]:
    """A new staging folder beside ``where`` and an open descriptor locking its marker. The marker is
    locked and written under another name first and then renamed (the lock goes with the file), so
    no other process ever sees it unlocked or unwritten."""
    for _ in range(100):
        token = secrets.token_hex(8)
        folder = where.parent / f"{STAGING}{where.name}{MARK}{token}"
        try:
            os.mkdir(folder)
            fd = os.open(folder / UNFINISHED_MARKER, os.O_RDWR | os.O_CREAT | os.O_EXCL | os.O_NOFOLLOW, 0o600)
        except FileExistsError:
            continue
        except FileNotFoundError:  # another writer's tidying took the folder while it was still empty
            continue
        except OSError as err:
            raise UwdepthError(f"{where.parent}: cannot create a staging folder there ({err.strerror})") from None
        try:
            try:
                fcntl.flock(fd, fcntl.LOCK_EX)  # nobody else opens this name: at once, unless locks are unsupported
            except OSError as err:
                if err.errno not in (errno.ENOLCK, errno.EOPNOTSUPP, errno.ENOSYS, errno.EBADF, errno.EINVAL):
                    raise
                # a filesystem without locks: a writer's folder cannot be told from a dead one's (clear_stale)
            os.write(fd, _marker_text(where, token).encode())
            os.rename(folder / UNFINISHED_MARKER, folder / STAGING_MARKER)
            return folder, fd
        except FileNotFoundError:  # taken meanwhile by another writer's tidying: try another folder
            os.close(fd)
        except OSError as err:
            os.close(fd)
            raise UwdepthError(f"{where.parent}: cannot create a staging folder there ({err.strerror})") from None
    raise UwdepthError(f"{where}: could not create a staging folder beside it")


def _claim_leftover(folder: Path, where: Path) -> int | None:
    """A lock on ``folder``'s marker where the folder proves it is an abandoned staging folder of
    ``where``, else None (with a warning, unless a live writer holds it). A folder that holds only a
    dead writer's unfinished marker is removed here."""
    token = folder.name[len(STAGING + where.name + MARK):]
    try:
        names = [p.name for p in folder.iterdir()] if not folder.is_symlink() else []
    except FileNotFoundError:  # removed meanwhile by another writer's tidying
        return None
    except OSError:
        names = []
    unfinished = names == [UNFINISHED_MARKER]  # a writer killed before its marker was written, or writing it
    if not unfinished and STAGING_MARKER not in names:
        _warn(f"{folder}: named like a staging folder of {where.name}, but has no {STAGING_MARKER}; left alone")
        return None
    marker_path, fd = folder / (UNFINISHED_MARKER if unfinished else STAGING_MARKER), None
    try:
        fd = os.open(marker_path, os.O_RDWR | os.O_NOFOLLOW | os.O_NONBLOCK)
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        marker, named, owner = os.fstat(fd), os.lstat(marker_path), os.lstat(folder).st_uid
    except (BlockingIOError, FileNotFoundError):  # a live writer's, or removed meanwhile
        return _close(fd)
    except OSError:
        _warn(f"{folder}: left by an earlier writer, or in use: this filesystem cannot tell (no file locks "
              "here); remove it yourself once no uwdepth command runs")
        return _close(fd)
    ours = S_ISREG(marker.st_mode) and marker.st_uid == owner == os.geteuid()
    if (marker.st_dev, marker.st_ino) != (named.st_dev, named.st_ino):  # replaced between the open and the lock
        return _close(fd)
    if unfinished:
        with contextlib.suppress(OSError):
            if ours:
                marker_path.unlink()
                folder.rmdir()
        return _close(fd)
    if not ours or marker.st_size > 4096 or os.read(fd, 4096).decode("utf-8", "replace") != _marker_text(where, token):
        _warn(f"{folder}: its {STAGING_MARKER} is not one uwdepth wrote for {where.name}, or another user's; "
              "left alone")
        return _close(fd)
    return fd


def _close(fd: int | None) -> None:
    if fd is not None:
        os.close(fd)


def _remove_staging(folder: Path) -> None:
    """Remove a staging folder of ours. What it holds goes first, an old copy renamed to ``trash``
    before that, so a kill meanwhile leaves a marked folder to clear, never half an old output to
    put back (only ``old`` is ever put back; an exchanged old copy is at ``new``, beside a target)."""
    if os.path.lexists(folder / OLD):
        os.rename(folder / OLD, folder / TRASH)
    for name in (TRASH, NEW):
        path = folder / name
        if path.is_dir() and not path.is_symlink():
            shutil.rmtree(path, ignore_errors=True)
        elif os.path.lexists(path):
            path.unlink()
    (folder / STAGING_MARKER).unlink(missing_ok=True)
    with contextlib.suppress(OSError):
        folder.rmdir()


def clear_stale(target: str | Path) -> None:
    """Tidy what killed writers of ``target`` left beside it: an old copy moved aside goes back where
    the target is missing (a kill between the two renames of a swap); the rest of a staging folder
    that proves it is ours is removed; anything else is left alone."""
    where = resolve_target(target)
    if not where.parent.is_dir():
        return
    stem = STAGING + where.name + MARK
    for folder in where.parent.glob(f"{glob.escape(stem)}*"):
        if MARK in folder.name[len(stem):]:  # another output's (x~1)
            continue
        with contextlib.suppress(OSError):  # an empty folder: a writer killed before its marker
            folder.rmdir()
            continue
        fd = _claim_leftover(folder, where)
        if fd is None:
            continue
        try:
            if not os.path.lexists(where) and os.path.lexists(folder / OLD):
                os.rename(folder / OLD, where)
                _fsync(where.parent)
            _remove_staging(folder)
        finally:
            os.close(fd)


# ---------------------------------------------------------------- renames
def _fsync(path: Path) -> None:
    """Flush a file, or a folder's entries, to disk."""
    fd = os.open(path, os.O_RDONLY | (os.O_DIRECTORY if path.is_dir() else 0))
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def _fsync_tree(path: Path) -> None:
    """Flush a staged file, or every file (links aside) and folder of a staged folder, to disk."""
    if not path.is_dir() or path.is_symlink():
        return None if path.is_symlink() or not path.exists() else _fsync(path)
    for root, _, files in os.walk(path):
        for name in (n for n in files if not os.path.islink(os.path.join(root, n))):
            _fsync(Path(root) / name)
        _fsync(Path(root))


_renames = 0  # renames of the publish in progress, for FAULT_ENV


def _rename(source: Path, destination: Path, target: Path, exchange: bool = False) -> bool:
    """One rename of a publish of ``target`` (``exchange``: swap the two, returning False where the
    filesystem cannot)."""
    global _renames
    if exchange:
        if not _exchange(source, destination):
            return False
    else:
        os.rename(source, destination)
    _renames += 1
    root = os.environ.get(FAULT_ROOT_ENV)
    if os.environ.get(FAULT_ENV) == str(_renames) and root and Path(os.path.realpath(root)) in target.parents:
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


def _swap_in(folder: Path, target: Path) -> Path | None:
    """Put ``folder``'s new output at ``target``; returns where the previous one now is, inside
    ``folder`` (None: there was none)."""
    if not os.path.lexists(target):
        _rename(folder / NEW, target, target)
        return None
    if _rename(folder / NEW, target, target, exchange=True):
        return folder / NEW
    _rename(target, folder / OLD, target)
    try:
        _rename(folder / NEW, target, target)
    except BaseException:
        with contextlib.suppress(OSError):  # else it stays at old, and the next writer puts it back
            os.rename(folder / OLD, target)
        raise
    return folder / OLD


def _swap_back(folder: Path, target: Path, old: Path | None) -> None:
    """Undo :func:`_swap_in`: the previous output back at ``target``, the new one in ``folder``."""
    if old is None:
        os.rename(target, folder / NEW)
    elif old.name == NEW:
        _exchange(old, target)
    else:
        os.rename(target, folder / NEW)
        os.rename(old, target)


# ---------------------------------------------------------------- a stage's outputs
class StagedOutputs:
    """The outputs of one stage, staged beside their targets and published together.

    ``dir(target)`` gives an empty staging folder, ``file(target)`` a staging file path;
    ``write_json`` and ``write_text`` stage small files. Nothing reaches a target until
    :meth:`publish` swaps every staged output in (:func:`stage_outputs` does at the end of its block).
    """

    def __init__(self) -> None:
        self._staged: dict[Path, tuple[Path, int]] = {}  # target -> (staging folder, marker lock)

    def _claim(self, target: str | Path, is_dir: bool) -> Path:
        where = resolve_target(target)
        if where in self._staged:
            raise ValueError(f"{target} is staged twice")
        try:
            where.parent.mkdir(parents=True, exist_ok=True)
        except OSError as err:  # a file on the way, a permission
            raise UwdepthError(f"{where.parent}: cannot create this folder for {where.name} ({err.strerror})") \
                from None
        clear_stale(where)
        self._staged[where] = _make_staging(where)
        payload = self._staged[where][0] / NEW
        payload.mkdir() if is_dir else payload.touch(exist_ok=False)
        return payload

    def dir(self, target: str | Path) -> Path:
        return self._claim(target, is_dir=True)

    def file(self, target: str | Path) -> Path:
        return self._claim(target, is_dir=False)

    def write_text(self, target: str | Path, text: str) -> None:
        self.file(target).write_text(text)

    def write_json(self, target: str | Path, data) -> None:
        self.write_text(target, to_json(data))

    def publish(self) -> None:
        """Swap every staged output in: all of them, or (on an error) none. Every staged copy is
        flushed to disk first, every target folder after."""
        global _renames
        _renames, swapped, current = 0, [], None
        try:
            for current, (folder, _) in self._staged.items():
                _fsync_tree(folder / NEW)
            for current, (folder, _) in self._staged.items():
                if os.path.islink(current):  # never swap through a link that appeared while the output was built
                    raise UwdepthError(f"{current}: became a link while it was being written; nothing replaced")
                swapped.append((current, folder, _swap_in(folder, current)))
            for folder in {t.parent for t in self._staged}:
                _fsync(folder)
        except BaseException as err:
            stuck = []
            for target, folder, old in reversed(swapped):
                try:  # each output on its own: a failure leaves the others undone
                    _swap_back(folder, target, old)
                except OSError:
                    stuck.append(target)
                    _warn(f"{target}: could not be put back as it was; both copies stay in {folder}")
                    os.close(self._staged.pop(target)[1])
            self.discard()
            if isinstance(err, OSError):  # a full disk, a permission: one line, not a traceback
                done = f"{len(stuck)} output(s) could not be put back" if stuck else "nothing was replaced"
                raise UwdepthError(f"{current}: cannot publish it ({err.strerror or err}); {done}") from None
            raise
        self.discard()

    def discard(self) -> None:
        """Remove every staging folder (after a publish, with the old copies in them). A folder
        whose old copy could not be put back stays, for the next writer of the output to restore."""
        for target, (folder, fd) in self._staged.items():
            try:
                if os.path.lexists(folder / OLD) and not os.path.lexists(target):
                    _warn(f"{target}: its previous copy could not be put back; the next write of it restores "
                          f"it from {folder}")
                else:
                    _remove_staging(folder)
            finally:
                os.close(fd)
        self._staged.clear()


class ScratchOutputs(StagedOutputs):
    """StagedOutputs that publish nothing: every output is staged in a private temporary folder
    and removed at the end (a DDP rank other than 0 runs the stage's code without writing it)."""

    def __init__(self) -> None:
        super().__init__()
        self._root = Path(tempfile.mkdtemp(prefix="uwdepth-scratch-"))
        self._paths: set[str] = set()

    def _claim(self, target: str | Path, is_dir: bool) -> Path:
        if str(target) in self._paths:
            raise ValueError(f"{target} is staged twice")
        self._paths.add(str(target))
        path = Path(tempfile.mkdtemp(dir=self._root)) / Path(target).name
        path.mkdir() if is_dir else path.touch()
        return path

    def publish(self) -> None:
        self.discard()

    def discard(self) -> None:
        shutil.rmtree(self._root, ignore_errors=True)
        self._paths.clear()


@contextlib.contextmanager
def scratch_outputs() -> Iterator[ScratchOutputs]:
    """stage_outputs' counterpart whose outputs are all thrown away, whether the block succeeds or not."""
    outputs = ScratchOutputs()
    try:
        yield outputs
    finally:
        outputs.discard()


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
    """Write ``data`` to ``path`` through a staging file and a rename."""
    atomic_write_with(path, lambda tmp: tmp.write_bytes(data))


def atomic_write_text(path: str | Path, text: str) -> None:
    atomic_write_bytes(path, text.encode())


def atomic_write_json(path: str | Path, data) -> None:
    atomic_write_text(path, to_json(data))
