"""The one atomic writer of every export (mmteleop.io.atomic): nothing half-written."""

from __future__ import annotations

from pathlib import Path

import pytest

from mmteleop.exceptions import UsageError
from mmteleop.io.atomic import atomic_output


def test_atomic_output_leaves_nothing_on_error(tmp_path: Path) -> None:
    out = tmp_path / "a.html"
    with pytest.raises(RuntimeError), atomic_output(out, "HTML") as tmp:
        tmp.write_text("half")
        raise RuntimeError("boom")
    assert list(tmp_path.iterdir()) == []
    with atomic_output(out, "HTML") as tmp:
        tmp.write_text("whole")
    assert out.read_text() == "whole" and list(tmp_path.iterdir()) == [out]
    with pytest.raises(UsageError, match="does not exist"), atomic_output(
            tmp_path / "no" / "x.html", "HTML"):
        pass
    with pytest.raises(UsageError, match="is not a folder"), atomic_output(out / "x", "HTML"):
        pass
    with pytest.raises(UsageError, match="it is a folder"), atomic_output(tmp_path, "HTML"):
        pass
