"""The layout rules of the brief, checked on the source: no module in swarm_mav over 600 lines, no
function over 60 lines. A rule may be broken only by an entry in the allow-lists below, each with
the reason it is kept; an entry that no longer breaks the rule fails too, so the lists only shrink."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[1] / "swarm_mav"
MAX_MODULE_LINES = 600
MAX_FUNCTION_LINES = 60

# module (relative to swarm_mav/) -> why it may stay over MAX_MODULE_LINES
MODULE_ALLOW: dict[str, str] = {}

# "module:qualified.name" -> why the function may stay over MAX_FUNCTION_LINES
FUNCTION_ALLOW: dict[str, str] = {
    # Left over 60 lines when issue 8 closed (the closing note names them): each reads top to
    # bottom as one sequence, and splitting it was not done in the time.
    "commands/simulate.py:main": "the simulate command's steps, output and messages in order",
    "control/certificate.py:certify": "the paper's conditions checked in order, one block each",
    "control/formation.py:shape_offsets": "one branch per shape kind",
    "coordinator/run.py:_fly_connected": "the flight phases in order, each with its way down",
    "link/codec.py:_lpn_scan": "the hot decode loop, kept whole for speed (bench_link.py)",
    "replay/load.py:load_replay": "one pass over the record's chunks and the checks on what it found",
    "replay/serve.py:load_serve_plan": "one pass over the record",
    "simulate.py:simulate_sampled": "the sampled loop and its exact plant",
}


def _modules() -> list[Path]:
    return sorted(PACKAGE.rglob("*.py"))


def _functions(tree: ast.AST) -> list[tuple[str, int]]:
    """(qualified name, lines from its first decorator or `def` to its last line) of every function."""
    out: list[tuple[str, int]] = []

    def walk(node: ast.AST, prefix: str) -> None:
        for child in ast.iter_child_nodes(node):
            if isinstance(child, (ast.FunctionDef, ast.AsyncFunctionDef)):
                first = min([child.lineno] + [d.lineno for d in child.decorator_list])
                name = prefix + child.name
                out.append((name, child.end_lineno - first + 1))  # type: ignore[operator]
                walk(child, name + ".")
            elif isinstance(child, ast.ClassDef):
                walk(child, prefix + child.name + ".")
            else:
                walk(child, prefix)

    walk(tree, "")
    return out


def _rel(path: Path) -> str:
    return path.relative_to(PACKAGE).as_posix()


def test_the_package_is_found() -> None:
    assert len(_modules()) > 40


def test_no_module_over_600_lines() -> None:
    long = {_rel(p): n for p in _modules() if (n := len(p.read_text(encoding="utf-8").splitlines())) > MAX_MODULE_LINES}
    unexpected = {m: n for m, n in long.items() if m not in MODULE_ALLOW}
    assert not unexpected, f"modules over {MAX_MODULE_LINES} lines: {unexpected}; split them along their jobs"
    stale = sorted(set(MODULE_ALLOW) - set(long))
    assert not stale, f"allowed long modules that are no longer long: {stale}; remove them from MODULE_ALLOW"


def test_no_function_over_60_lines() -> None:
    long: dict[str, int] = {}
    for p in _modules():
        tree = ast.parse(p.read_text(encoding="utf-8"), filename=str(p))
        for name, n in _functions(tree):
            if n > MAX_FUNCTION_LINES:
                long[f"{_rel(p)}:{name}"] = n
    unexpected = {f: n for f, n in long.items() if f not in FUNCTION_ALLOW}
    assert not unexpected, f"functions over {MAX_FUNCTION_LINES} lines: {unexpected}"
    stale = sorted(set(FUNCTION_ALLOW) - set(long))
    assert not stale, f"allowed long functions that are no longer long: {stale}; remove them from FUNCTION_ALLOW"


@pytest.mark.parametrize("source, expected", [
    ("def f():\n" + "    x = 1\n" * 61, [("f", 62)]),
    ("class C:\n    @staticmethod\n    def g():\n        pass\n", [("C.g", 3)]),
    ("def outer():\n    def inner():\n        pass\n", [("outer", 3), ("outer.inner", 2)]),
])
def test_function_lengths_are_measured(source: str, expected: list[tuple[str, int]]) -> None:
    assert _functions(ast.parse(source)) == expected
