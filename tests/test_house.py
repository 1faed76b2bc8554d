"""The house stays easy to read: short functions and stage doors, and calls that name their
arguments once there are more than five."""

import ast

from conftest import REPO

FUNCTION_LINES, STAGE_LINES, POSITIONAL = 60, 90, 5
# Signatures others fix: DVC's compose_and_dump (wrapped as DVC calls it), autograd's forward.
FIXED_SIGNATURES = {"compose_and_dump", "forward"}


def _functions(path):
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
            yield node


def _lines_without_docstring(fn) -> int:
    body = fn.body
    if len(body) > 1 and isinstance(body[0], ast.Expr) and isinstance(body[0].value, ast.Constant) \
            and isinstance(body[0].value.value, str):
        body = body[1:]
    return fn.end_lineno - body[0].lineno + 1


def _code():
    return [*sorted((REPO / "src" / "uwdepth").rglob("*.py")), *sorted((REPO / "stages").glob("*.py"))]


def test_no_function_is_longer_than_sixty_lines_and_no_stage_longer_than_ninety():
    long = [f"{p.relative_to(REPO)}:{fn.name} {_lines_without_docstring(fn)}" for p in _code() for fn in _functions(p)
            if _lines_without_docstring(fn) > FUNCTION_LINES]
    doors = [f"{p.relative_to(REPO)} {n}" for p in sorted((REPO / "stages").glob("*.py"))
             if (n := len(p.read_text().splitlines())) > STAGE_LINES]
    assert long == [] and doors == []


def test_a_function_takes_at_most_five_positional_parameters():
    """Past five, a parameter is keyword-only, so that a call names what it passes."""
    wide = []
    for p in _code():
        for fn in _functions(p):
            positional = [a.arg for a in fn.args.posonlyargs + fn.args.args if a.arg not in ("self", "cls", "ctx")]
            if len(positional) > POSITIONAL and fn.name not in FIXED_SIGNATURES:
                wide.append(f"{p.relative_to(REPO)}:{fn.name} {len(positional)}")
    assert wide == []


def test_the_line_count_skips_the_docstring_only():
    fn = next(_functions_of('def f():\n    """Doc\n    string."""\n    a = 1\n    return a\n'))
    assert _lines_without_docstring(fn) == 2


def _functions_of(source: str):
    return (n for n in ast.walk(ast.parse(source)) if isinstance(n, ast.FunctionDef))
