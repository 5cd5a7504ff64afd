"""mmteleop_app.served_bench: the served phase of the bench, outside the library."""

from __future__ import annotations

import subprocess
import sys

from mmteleop_app.served_bench import StampedSimulation


def test_the_bench_imports_neither_viser_nor_the_app() -> None:
    code = ("import sys, mmteleop.bench; "
            "print(sorted(m for m in sys.modules if m.split('.')[0] in ('viser', 'app')))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True)
    assert out.stdout.strip() == "[]"


def test_stamped_simulation_keeps_the_last_steps() -> None:
    sim = StampedSimulation(capacity=4)
    sim.starts[:] = [10, 20, 30, 40]
    sim.ends[:] = [11, 21, 31, 41]
    sim.count = 6  # steps 4 and 5 overwrote slots 0 and 1
    starts, ends = sim.window(0, 6)  # only the last 4 are held
    assert starts.tolist() == [30, 40, 10, 20]
    assert ends.tolist() == [31, 41, 11, 21]
