"""mmteleop's public API: every name resolves, nothing heavy at import, the README runs."""

from __future__ import annotations

import importlib
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

import mmteleop

REPO = Path(__file__).resolve().parents[1]


def test_every_public_name_resolves_to_its_module_s_object() -> None:
    assert set(mmteleop.__all__) == {*mmteleop._EXPORTS, "__version__"}
    for name, module in mmteleop._EXPORTS.items():
        obj = getattr(mmteleop, name)
        assert obj is getattr(sys.modules[module], name), name
    assert set(mmteleop.__all__) <= set(dir(mmteleop))


@pytest.mark.parametrize("package", ["mmteleop.control", "mmteleop.control.controllers",
                                     "mmteleop.sim", "mmteleop.runtime"])
def test_every_lazily_re_exported_name_resolves(package: str) -> None:
    """The packages that re-export their names at first use (mmteleop._lazy, issue 23)."""
    pkg = importlib.import_module(package)
    assert set(pkg.__all__) == set(pkg._EXPORTS) and set(pkg.__all__) <= set(dir(pkg))
    for name, module in pkg._EXPORTS.items():
        assert getattr(pkg, name) is getattr(importlib.import_module(module), name), name
    with pytest.raises(AttributeError, match="no_such_name"):
        pkg.no_such_name  # noqa: B018


def test_an_unknown_name_is_an_attribute_error() -> None:
    try:
        mmteleop.no_such_name  # noqa: B018
    except AttributeError as exc:
        assert "no_such_name" in str(exc)
    else:
        raise AssertionError("no AttributeError")


def test_import_mmteleop_loads_neither_pinocchio_nor_numba_nor_viser() -> None:
    code = ("import sys, mmteleop; "
            "print(sorted({m.split('.')[0] for m in sys.modules} & "
            "{'pinocchio', 'numba', 'viser', 'mmteleop_app'}))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True)
    assert out.stdout.strip() == "[]"


def test_the_readme_python_example_runs(tmp_path: Path) -> None:
    readme = (REPO / "README.md").read_text(encoding="utf-8")
    section = readme[readme.index("## From Python"):]
    code = re.search(r"```python\n(.*?)```", section, re.S)
    assert code is not None
    out = subprocess.run([sys.executable, "-c", code.group(1)], cwd=tmp_path,
                         capture_output=True, text=True, timeout=600, check=False,
                         env={**os.environ, "PYTHONPATH": str(REPO)})
    assert out.returncode == 0, out.stderr
    assert re.fullmatch(r"30001 steps, final \|e_p\| = \S+ m\n", out.stdout), out.stdout
    assert (tmp_path / "paper.mcap").stat().st_size > 0
