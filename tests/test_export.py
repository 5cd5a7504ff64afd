"""Tests of :mod:`mmteleop.io.export`: CSV table and PNG figures."""

from __future__ import annotations

import csv
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from mmteleop.exceptions import RecordingError
from mmteleop.io import Recorder, Recording, read_recording
from mmteleop.io.export import CSV_COLUMNS, PLOT_FILES, export_csv, export_plots
from mmteleop.state import StepState

REPO_ROOT = Path(__file__).resolve().parents[1]


def make_state(i: int, dt: float = 1e-3) -> StepState:
    """A synthetic state with distinct, known, non-round values in every field."""
    t = i * dt
    k = np.arange(1, 9, dtype=float)
    return StepState(
        t=t,
        eps=0.0 if t < 1.0 else (1.0 if t < 2.0 else 0.6),
        p_world_target=np.array([1.0, 2.0, 3.0]) + t / 3,
        q_world_target=np.array([np.cos(t / 2), 0.1, 0.2, np.sin(t / 2)]),
        p_world_ee=np.array([np.sin(t), np.cos(t), 0.3 + t / 7]),
        q_world_ee=np.array([0.9, 0.1 * np.cos(t), 0.1 * np.sin(t), 0.4]),
        e_p=np.array([0.1 * np.sin(2 * t), -0.2 * np.cos(3 * t), 0.05 * np.exp(-t)]),
        e_o=np.array([1e-3 * np.sin(t), 2e-3 * np.cos(t), -3e-3 * np.sin(5 * t)]),
        base=np.array([0.2 * t, -0.1 * t, np.pi / 7 + t / 11]),
        v_x=0.3 * np.cos(t),
        omega=-0.2 * np.sin(1.3 * t),
        v_y=0.01 * np.sin(17 * t),
        q=np.sin(k * t) / k,
        dq=np.cos(k * t) / 3,
    )


def make_recording(n: int = 3000, name: str = "run.mcap") -> Recording:
    return Recording(
        path=Path(name),
        metadata={},
        states=tuple(make_state(i) for i in range(n)),
        truncated=False,
    )


EXPECTED_COLUMNS = (
    "t eps target_x target_y target_z target_qw target_qx target_qy target_qz "
    "ee_x ee_y ee_z ee_qw ee_qx ee_qy ee_qz ep_x ep_y ep_z eo_x eo_y eo_z "
    "base_x base_y base_phi v_x omega v_y "
    "q1 q2 q3 q4 q5 q6 q7 q8 dq1 dq2 dq3 dq4 dq5 dq6 dq7 dq8"
).split()


def expected_row(state: StepState) -> dict[str, float]:
    """The StepState value each CSV column must hold (written independently of the exporter)."""
    row = {name: float(getattr(state, name)) for name in ("t", "eps", "v_x", "omega", "v_y")}
    for prefix, pos, quat in (
        ("target", state.p_world_target, state.q_world_target),
        ("ee", state.p_world_ee, state.q_world_ee),
    ):
        row.update({f"{prefix}_{a}": float(pos[i]) for i, a in enumerate("xyz")})
        row.update({f"{prefix}_q{a}": float(quat[i]) for i, a in enumerate("wxyz")})
    row.update({f"ep_{a}": float(state.e_p[i]) for i, a in enumerate("xyz")})
    row.update({f"eo_{a}": float(state.e_o[i]) for i, a in enumerate("xyz")})
    row.update({f"base_{a}": float(state.base[i]) for i, a in enumerate(("x", "y", "phi"))})
    row.update({f"q{j + 1}": float(state.q[j]) for j in range(8)})
    row.update({f"dq{j + 1}": float(state.dq[j]) for j in range(8)})
    assert len(row) == len(EXPECTED_COLUMNS)
    return row


# ---------------------------------------------------------------------- CSV


def test_csv_columns_exact() -> None:
    assert list(CSV_COLUMNS) == EXPECTED_COLUMNS
    assert len(CSV_COLUMNS) == 2 + 7 + 7 + 3 + 3 + 3 + 3 + 8 + 8


def test_export_csv_header_rows_and_values(tmp_path: Path) -> None:
    recording = make_recording(1500)
    out = export_csv(recording, tmp_path / "run.csv")
    assert out == tmp_path / "run.csv"
    with open(out, newline="") as f:
        rows = list(csv.reader(f))
    assert rows[0] == EXPECTED_COLUMNS
    assert len(rows) == 1 + len(recording.states)
    for state, row in zip(recording.states, rows[1:], strict=True):
        assert len(row) == len(EXPECTED_COLUMNS)
        expected = expected_row(state)
        for column, text in zip(EXPECTED_COLUMNS, row, strict=True):
            # full precision: parses back to exactly the same float
            assert float(text) == expected[column], (column, state.t)


def test_export_csv_from_file_round_trip(tmp_path: Path) -> None:
    """Recorder -> read_recording -> CSV keeps every bit."""
    states = [make_state(i) for i in range(200)]
    with Recorder(tmp_path / "r.mcap", {}) as rec:
        for s in states:
            rec.write(s)
    out = export_csv(read_recording(tmp_path / "r.mcap"), tmp_path / "r.csv")
    with open(out, newline="") as f:
        rows = list(csv.DictReader(f))
    assert [float(r["dq5"]) for r in rows] == [float(s.dq[4]) for s in states]
    assert [float(r["ee_qx"]) for r in rows] == [float(s.q_world_ee[1]) for s in states]


def test_export_csv_empty_recording(tmp_path: Path) -> None:
    out = export_csv(make_recording(0), tmp_path / "e.csv")
    assert out.read_text().splitlines() == [",".join(EXPECTED_COLUMNS)]


def test_export_csv_unwritable(tmp_path: Path) -> None:
    with pytest.raises(RecordingError) as exc:
        export_csv(make_recording(3), tmp_path / "missing" / "x.csv")
    assert "\n" not in str(exc.value) and "x.csv" in str(exc.value)


# ---------------------------------------------------------------------- plots


@pytest.fixture(scope="module")
def plots(tmp_path_factory: pytest.TempPathFactory) -> list[Path]:
    out_dir = tmp_path_factory.mktemp("plots") / "nested" / "figs"
    return export_plots(make_recording(3000), out_dir)


def test_plots_written_with_expected_names(plots: list[Path]) -> None:
    assert [p.name for p in plots] == [
        "position_errors.png",
        "platform_velocities.png",
        "arm_joint_velocities.png",
        "orientation_errors.png",
        "overview.png",
    ]
    assert tuple(p.name for p in plots) == PLOT_FILES
    for p in plots:
        assert p.is_file() and p.stat().st_size > 10_000, p
        assert p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_plot_pixel_sizes_and_not_blank(plots: list[Path]) -> None:
    import matplotlib.image as mpimg

    for p in plots:
        img = mpimg.imread(p)
        expected = (1500, 1200) if p.name == "overview.png" else (600, 1080)
        assert img.shape[:2] == expected, (p.name, img.shape)
        assert float(np.std(img[..., :3])) > 0.05, p.name


def test_eps_shading_visible(plots: list[Path]) -> None:
    """The fixture has ε = 0 for t < 1 s and ε = 1 for 1 s <= t < 2 s (of 3 s): the background
    of the main axes must be white in the first third and clearly grey in the second."""
    import matplotlib.image as mpimg

    gray = mpimg.imread(plots[0])[..., :3].mean(axis=2)
    h, w = gray.shape
    rows = slice(int(0.1 * h), int(0.65 * h))  # main axes, above the ε strip
    eps0 = float(np.median(gray[rows, int(0.12 * w) : int(0.26 * w)]))
    eps1 = float(np.median(gray[rows, int(0.37 * w) : int(0.50 * w)]))
    assert eps0 > 0.97, eps0
    assert eps1 < eps0 - 0.1, (eps0, eps1)


def test_plots_of_empty_recording_raise(tmp_path: Path) -> None:
    with pytest.raises(RecordingError) as exc:
        export_plots(make_recording(0), tmp_path)
    assert "no steps" in str(exc.value)
    assert not list(tmp_path.iterdir())


def test_single_step_recording_plots_and_dpi(tmp_path: Path) -> None:
    import matplotlib.image as mpimg

    paths = export_plots(make_recording(1), tmp_path, dpi=100)
    assert len(paths) == 5 and all(p.stat().st_size > 0 for p in paths)
    assert mpimg.imread(paths[0]).shape[:2] == (500, 900)
    assert mpimg.imread(paths[-1]).shape[:2] == (1250, 1000)


def test_import_does_not_load_matplotlib() -> None:
    code = "import sys, mmteleop.io.export; print('matplotlib' in sys.modules)"
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, cwd=REPO_ROOT, check=True
    )
    assert out.stdout.strip() == "False"


def test_eps_strip_shows_the_velocity_scale() -> None:
    """Issue 4: the figures show eps and the velocity-limit scale over time."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from mmteleop.io.export import _plot_eps_strip, _Series
    from mmteleop.state import StepState

    states = [StepState(t=0.01 * k, eps=0.5, velocity_scale=1.0 - 0.004 * k) for k in range(100)]
    fig, ax = plt.subplots()
    _plot_eps_strip(ax, _Series.of(states))
    lines = {line.get_label(): line for line in ax.get_lines()}
    assert set(lines) >= {"ε", "velocity scale"}
    np.testing.assert_allclose(lines["velocity scale"].get_ydata(),
                               [s.velocity_scale for s in states])
    plt.close(fig)
