"""The package's own import graph: which of its source files a script or module runs.

The training resume fingerprint hashes the files the training loop imports, and a
test checks that every stage's ``deps`` in dvc.yaml cover the files its script
imports: both read the graph from here, statically (lazy imports inside functions
count too), so neither can drift from the code.
"""

from __future__ import annotations

import ast
import hashlib
from pathlib import Path

PACKAGE = "uwdepth"
PACKAGE_ROOT = Path(__file__).resolve().parent

# Plumbing that cannot change an output: the error types and (see is_exempt) the package's face.
# atomic.py is not among them: its to_json formats every metrics file.
EXEMPT = frozenset({"errors.py"})


def module_file(name: str, package_root: Path = PACKAGE_ROOT) -> Path | None:
    """'uwdepth.models.nets' -> .../uwdepth/models/nets.py (or a package's __init__.py); None if not ours."""
    parts = name.split(".")
    if parts[0] != package_root.name:
        return None
    base = package_root.joinpath(*parts[1:])
    if base.with_suffix(".py").is_file():
        return base.with_suffix(".py")
    if (base / "__init__.py").is_file():
        return base / "__init__.py"
    return None


def module_name(path: Path, package_root: Path = PACKAGE_ROOT) -> str:
    """The dotted name of a source file inside the package (a package's __init__ names the package)."""
    parts = list(path.resolve().relative_to(package_root.parent).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


def direct_imports(path: Path, package_root: Path = PACKAGE_ROOT) -> set[Path]:
    """The package's files one file imports anywhere in its body, packages' __init__ files included."""
    path = Path(path).resolve()
    tree = ast.parse(path.read_text(), str(path))
    inside = path.is_relative_to(package_root)
    here = module_name(path, package_root).split(".") if inside else []
    if inside and path.name != "__init__.py":
        here = here[:-1]  # relative imports resolve against the containing package
    names: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = here[: len(here) - (node.level - 1)]
                module = ".".join(base + ([node.module] if node.module else []))
            else:
                module = node.module or ""
            names.add(module)
            names.update(f"{module}.{alias.name}" for alias in node.names)  # 'from pkg import module'
    files = set()
    for name in names:
        parts = name.split(".")
        for i in range(1, len(parts) + 1):  # importing a.b.c runs a/__init__ and a/b/__init__ too
            found = module_file(".".join(parts[:i]), package_root)
            if found is not None:
                files.add(found)
    return files


def import_closure(entry: Path, package_root: Path = PACKAGE_ROOT) -> set[Path]:
    """Every package file that running ``entry`` can import, directly or through others (entry excluded)."""
    entry = Path(entry).resolve()
    seen: set[Path] = set()
    todo = [entry]
    while todo:
        path = todo.pop()
        if path in seen:
            continue
        seen.add(path)
        todo.extend(direct_imports(path, package_root) - seen)
    seen.discard(entry)
    return seen


def is_exempt(path: Path, package_root: Path = PACKAGE_ROOT) -> bool:
    """Plumbing that cannot change an output (see EXEMPT), and the top package's __init__."""
    path = Path(path).resolve()
    return path in {package_root / name for name in EXEMPT} or path == package_root / "__init__.py"


def code_fingerprint(files: set[Path] | list[Path], package_root: Path = PACKAGE_ROOT) -> str:
    """SHA-256 over the contents of the non-exempt files, in a stable order of their package paths."""
    digest = hashlib.sha256()
    for path in sorted((Path(f).resolve() for f in files), key=lambda p: p.relative_to(package_root).as_posix()):
        if not is_exempt(path, package_root):
            digest.update(path.relative_to(package_root).as_posix().encode() + b"\0")
            digest.update(path.read_bytes())
    return digest.hexdigest()
