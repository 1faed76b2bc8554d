"""The folders uwdepth's commands hand the user (predict, evaluate and export --out): replaced only
while they hold exactly what an earlier uwdepth command wrote there, and never if they hold an input.
"""

from __future__ import annotations

import contextlib
import json
import os
from pathlib import Path
from typing import Iterator

from uwdepth.atomic import stage_outputs, to_json
from uwdepth.checksum import sha256_of
from uwdepth.errors import UwdepthError

# Written into every folder a uwdepth command hands the user (predict/evaluate/export --out): the
# files that command wrote there, each with its size and hash. Such a folder may be replaced only
# while it holds exactly those files, so a file the user added or changed is never deleted.
OUTPUT_MARKER = ".uwdepth-output"
MAX_MARKER_BYTES = 16 * 2**20


def _written_files(folder: Path) -> dict[str, dict]:
    """Every file (with its size and sha256) and folder below folder, the marker aside; UwdepthError
    naming the first entry that is neither a plain file nor a folder, or cannot be read."""
    files = {}
    for root, dirs, names in os.walk(folder):
        for name in sorted(dirs + names):
            path = Path(root) / name
            if path.is_symlink() or not (path.is_dir() or path.is_file()):
                raise UwdepthError(f"{path}: a link or special file that no uwdepth command writes")
            key = path.relative_to(folder).as_posix()
            try:
                if path.is_dir():
                    files[key] = {"folder": True}
                elif path != folder / OUTPUT_MARKER:
                    files[key] = {"size": path.stat().st_size, "sha256": sha256_of(path)}
            except OSError as err:
                raise UwdepthError(f"{path}: cannot be read ({err.strerror})") from None
    return files


def _unlisted_file(folder: Path, out: Path) -> str | None:
    """Why replacing folder, an earlier --out, would destroy what no uwdepth command wrote; None if it would not."""
    marker = folder / OUTPUT_MARKER
    if marker.is_symlink() or not marker.is_file():
        return f"an existing folder that no uwdepth command wrote (no {OUTPUT_MARKER})"
    try:
        if marker.stat().st_size > MAX_MARKER_BYTES:
            raise ValueError("too large")
        listed = json.loads(marker.read_text())["files"]
        if not isinstance(listed, dict):
            raise TypeError("not a table")
    except (OSError, ValueError, KeyError, TypeError):
        return f"its {OUTPUT_MARKER} is not one a uwdepth command wrote"
    try:
        found = _written_files(folder)
    except UwdepthError as err:
        return f"holds {err}"
    for name, entry in found.items():
        if listed.get(name) != entry:
            return f"holds {out / name}, which uwdepth did not write (or was changed since)"
    return None


def resolve_out(out: str | Path) -> Path:
    """The one path every check and rename of ``--out`` uses: its folder as the OS resolves it, plus
    its own name. A path with '..' in it is refused outright: text and the OS can read it two ways."""
    given = Path(out).expanduser()
    if ".." in given.parts:
        raise UwdepthError(f"--out {out}: holds '..'; name the folder without it")
    given = given if given.is_absolute() else Path.cwd() / given
    return Path(os.path.realpath(given.parent)) / given.name


def check_user_output(out: str | Path, inputs: tuple[str | Path, ...] = ()) -> Path:
    """Refuse (UwdepthError, nothing touched) an --out that replacing would destroy what uwdepth
    did not write: an existing file or link, the working folder, the filesystem root, the home folder
    or a folder above any of them, a folder holding any input or inside one, or an existing folder
    holding any file its marker does not list as written by uwdepth, with that size and hash.
    Returns the resolved path (:func:`resolve_out`)."""
    where = resolve_out(out)
    if where.is_symlink() or (where.exists() and not where.is_dir()):
        raise UwdepthError(f"--out {out}: an existing file or link; name a new folder")
    protected = {Path.cwd().resolve(), Path(where.anchor)}
    try:
        protected.add(Path.home().resolve())
    except (RuntimeError, KeyError):  # no HOME and no passwd entry (a container's arbitrary user)
        pass
    if any(where == p or where in p.parents for p in protected):
        raise UwdepthError(f"--out {out}: the working folder, the home folder, the root or a folder above them; "
                           "name a new folder")
    for source in inputs:
        path = Path(source).expanduser().resolve()
        if where == path or where in path.parents:
            raise UwdepthError(f"--out {out}: holds the input {source}; name a new folder")
        if path in where.parents:
            raise UwdepthError(f"--out {out}: lies inside the input {source}; name a folder outside it")
    problem = _unlisted_file(where, out) if where.is_dir() else None
    if problem:
        raise UwdepthError(f"--out {out}: {problem}; name a new folder or remove it yourself")
    return where


@contextlib.contextmanager
def user_output(out: str | Path, inputs: tuple[str | Path, ...], command: str) -> Iterator[Path]:
    """A staging folder for a command's --out, checked by :func:`check_user_output` first and again
    before it is swapped in: it replaces out only if the block succeeds, with a marker listing every
    file written there."""
    where = check_user_output(out, inputs)
    with stage_outputs() as outputs:
        folder = outputs.dir(where)
        yield folder
        (folder / OUTPUT_MARKER).write_text(to_json({"written_by": f"uwdepth {command}",
                                                     "files": _written_files(folder)}))
        if check_user_output(out, inputs) != where:  # a folder on the way became a link during a long run
            raise UwdepthError(f"--out {out}: now resolves to another folder than when the command started; "
                               "nothing was replaced")
