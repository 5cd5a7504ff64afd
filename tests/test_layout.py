"""The layout's size rules (docs/architecture.md), checked on every module of the library
and the app: no module over 500 lines, no class over 300, no function over 80.

The layering rules are import-linter's (``lint-imports``, contracts in pyproject.toml);
branches and statements per function are ruff's (PLR0912, PLR0915).
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
SOURCES = sorted([*(REPO / "mmteleop").rglob("*.py"), *(REPO / "app").rglob("*.py")])
MAX_MODULE, MAX_CLASS, MAX_FUNCTION = 500, 300, 80


def _span(node: ast.AST) -> int:
    start = min([node.lineno, *(d.lineno for d in getattr(node, "decorator_list", []))])
    return int(node.end_lineno or node.lineno) - start + 1  # type: ignore[attr-defined]


def test_there_are_sources_to_check() -> None:
    assert len(SOURCES) > 40


@pytest.mark.parametrize("path", SOURCES, ids=lambda p: str(p.relative_to(REPO)))
def test_sizes(path: Path) -> None:
    text = path.read_text(encoding="utf-8")
    too_big = []
    if len(text.splitlines()) > MAX_MODULE:
        too_big.append(f"module: {len(text.splitlines())} lines > {MAX_MODULE}")
    for node in ast.walk(ast.parse(text)):
        if isinstance(node, ast.ClassDef) and _span(node) > MAX_CLASS:
            too_big.append(f"class {node.name}: {_span(node)} lines > {MAX_CLASS}")
        elif isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
            if _span(node) > MAX_FUNCTION:
                too_big.append(f"function {node.name}: {_span(node)} lines > {MAX_FUNCTION}")
    assert not too_big, too_big
