"""docs/architecture.md stays true to the code (issue 23, item 8): its layer diagram
names every module of the library and the app, and every module it names exists."""

from __future__ import annotations

import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
DOC = ROOT / "docs" / "architecture.md"
PACKAGES = {"mmteleop": ROOT / "mmteleop", "mmteleop_app": ROOT / "app" / "mmteleop_app"}


def _modules() -> list[Path]:
    """Every module of both packages (not ``__init__`` or ``__main__``)."""
    return sorted(p for root in PACKAGES.values() for p in root.rglob("*.py")
                  if p.stem not in ("__init__", "__main__"))


def _diagram() -> str:
    """The layer diagram: the first fenced block of the document."""
    return DOC.read_text(encoding="utf-8").split("```")[1]


def _stems() -> set[str]:
    return {p.stem for p in _modules()}


def test_there_are_modules_and_a_diagram() -> None:
    assert len(_modules()) > 100
    assert "mmteleop_app" in _diagram()


def test_every_module_is_in_the_diagram() -> None:
    words = set(re.findall(r"[A-Za-z_][A-Za-z0-9_]*", _diagram()))
    missing = [str(p.relative_to(ROOT)) for p in _modules() if p.stem not in words]
    assert not missing, f"docs/architecture.md's diagram does not name: {missing}"


def test_every_module_like_name_in_the_diagram_exists() -> None:
    """Names with an underscore (``state_ring``, ``_kernel``; not channels like
    ``/tf``) and ``folder/name`` paths
    in the diagram are modules, packages or the packages themselves."""
    text = _diagram()
    packages = {p.name for root in PACKAGES.values() for p in root.rglob("*") if p.is_dir()}
    known = _stems() | packages | set(PACKAGES) | {"ignore_imports"}
    # Not after a "/": /joint_states is a channel, not a module.
    snake = set(re.findall(r"(?<![/\w])_?[a-z][a-z0-9]*(?:_[a-z0-9]+)+\b"
                           r"|(?<![/\w])_[a-z][a-z0-9]*\b", text))
    unknown = sorted(n for n in snake if n not in known)
    assert not unknown, f"the diagram names modules that do not exist: {unknown}"
    for folder, name in re.findall(r"\b([a-z_]+)/([a-z_]+)\b", text):
        assert any(p.parent.name == folder and p.stem == name for p in _modules()), \
            f"{folder}/{name}"


def test_every_module_path_in_the_document_exists() -> None:
    paths = re.findall(r"`((?:mmteleop|app)/[\w/]+\.py)`", DOC.read_text(encoding="utf-8"))
    assert paths
    assert [p for p in paths if not (ROOT / p).exists()] == []
