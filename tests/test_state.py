"""The state message's JSON encoding (mmteleop.state): exact, and readable back."""

from __future__ import annotations

import dataclasses
import json
import math
from dataclasses import replace
from pathlib import Path

import numpy as np

from mmteleop.recording import Recorder, read_recording
from mmteleop.state import StepState


def same_bits(a: object, b: object) -> bool:
    """The same float64 values, bit for bit (shape, signs of zeros and NaNs included)."""
    x = np.asarray(a, dtype=float)
    y = np.asarray(b, dtype=float)
    return x.shape == y.shape and x.tobytes() == y.tobytes()


# ----------------------------------------------------------------------- JSON encoding


def reference_json(state: StepState) -> bytes:
    return json.dumps(state.to_json_dict(), separators=(",", ":")).encode()


SPECIAL = [
    0.0, -0.0, 1e-300, -1e-300, 5e-324, 2.2250738585072014e-308, 1e300, -1.7976931348623157e308,
    1.0, 0.1, 1 / 3, 123456789.123456789, 1e16, 1e22, 1e-7,
]


def random_state(rng: np.random.Generator, special: bool) -> StepState:
    def value() -> float:
        if special and rng.random() < 0.4:
            return float(rng.choice(SPECIAL))
        return float(rng.normal() * 10.0 ** rng.integers(-8, 8))

    kwargs: dict[str, object] = {}
    for f in dataclasses.fields(StepState):
        default = getattr(StepState(), f.name)
        if isinstance(default, np.ndarray):
            kwargs[f.name] = np.array([value() for _ in range(default.size)])
        elif isinstance(default, str):
            kwargs[f.name] = str(rng.choice(["manual", "reach", 'qu"ote\\', "\u00e9\u20ac\n"]))
        else:
            kwargs[f.name] = value()
    return StepState(**kwargs)  # type: ignore[arg-type]


def test_json_bytes_are_json_dumps_bytes() -> None:
    rng = np.random.default_rng(7)
    for i in range(3000):
        state = random_state(rng, special=i % 2 == 0)
        assert state.to_json_bytes() == reference_json(state)
    # non-finite values, numpy scalars, lists, other dtypes: the generic path, same bytes
    base = random_state(rng, special=False)
    odd = [
        replace(base, t=math.nan), replace(base, v_x=math.inf), replace(base, omega=-math.inf),
        replace(base, q=np.array([math.nan] * 8)), replace(base, e_p=np.array([1e308, 1e308, 0.0])),
        replace(base, eps=np.float64(0.25)), replace(base, dq=list(range(8))),  # type: ignore[arg-type]
        replace(base, q=np.arange(8)), replace(base, base=np.zeros(3, dtype=np.float32)),
        replace(base, e_o=np.zeros(4)),
    ]
    for state in odd:
        assert state.to_json_bytes() == reference_json(state)


def test_json_round_trip_is_exact_through_a_recording(tmp_path: Path) -> None:
    rng = np.random.default_rng(8)
    states = [random_state(rng, special=True) for _ in range(300)]
    states = [replace(s, t=i * 1e-3) for i, s in enumerate(states)]  # log times in order
    states.append(replace(states[-1], t=1.0, v_y=math.nan, q=np.array([math.nan] + [0.0] * 7)))
    with Recorder(tmp_path / "rt.mcap", {}) as rec:
        for s in states:
            rec.write(s)
    back = read_recording(tmp_path / "rt.mcap").states
    assert len(back) == len(states)
    for a, b in zip(states, back, strict=True):
        for f in dataclasses.fields(StepState):
            x, y = getattr(a, f.name), getattr(b, f.name)
            assert (x == y) if isinstance(x, str) else same_bits(x, y), f.name
