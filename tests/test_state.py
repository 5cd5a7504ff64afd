"""The state message's JSON encoding (mmteleop.state): exact, and readable back."""

from __future__ import annotations

import dataclasses
import json
import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from mmteleop.io import Recorder, read_recording
from mmteleop.state import StepState, encode_json_batch, state_json_schema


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


def assert_decodes_like_reference(message: bytes, state: StepState) -> None:
    """``message`` reads back (json.loads) to the same keys, in order, and the same values,
    floats bit for bit, as the reference encoding of ``state``."""
    got, want = json.loads(message), json.loads(reference_json(state))
    assert list(got) == list(want)
    for key, value in want.items():
        if isinstance(value, str):
            assert got[key] == value, key
        else:
            assert same_bits(got[key], value), (key, got[key], value)


def test_to_json_bytes_is_the_reference() -> None:
    rng = np.random.default_rng(6)
    for _ in range(50):
        state = random_state(rng, special=True)
        assert state.to_json_bytes() == reference_json(state)


@pytest.mark.parametrize("size", [1, 2, 7, 256, 300])
def test_batch_messages_read_back_like_the_reference(size: int) -> None:
    rng = np.random.default_rng(size)
    states = [random_state(rng, special=i % 2 == 0) for i in range(size)]
    messages = encode_json_batch(states)
    assert len(messages) == size
    for message, state in zip(messages, states, strict=True):
        assert_decodes_like_reference(message, state)
        assert message.startswith(b'{"t":') and b" " not in message.replace(b"\\u20ac", b"")


def test_batch_of_nothing() -> None:
    assert encode_json_batch([]) == []


def test_batch_floats_are_exact_for_any_bit_pattern() -> None:
    """Every finite double (random bit patterns, subnormals, extremes) reads back exactly."""
    rng = np.random.default_rng(9)
    values = rng.integers(0, 2**64, size=45 * 4000, dtype=np.uint64).view(np.float64)
    values = values[np.isfinite(values)]
    values = np.concatenate([np.array(SPECIAL * 3), values])[: 45 * 2000].reshape(2000, 45)
    names = [f.name for f in dataclasses.fields(StepState)]
    states = []
    for row in values:
        kwargs: dict[str, object] = {}
        k = 0
        for name in names:
            default = getattr(StepState(), name)
            if isinstance(default, np.ndarray):
                kwargs[name] = row[k : k + default.size].copy()
                k += default.size
            elif isinstance(default, float):
                kwargs[name] = float(row[k])
                k += 1
        assert k == 45
        states.append(StepState(**kwargs))  # type: ignore[arg-type]
    for message, state in zip(encode_json_batch(states), states, strict=True):
        assert_decodes_like_reference(message, state)


def test_batch_non_finite_values_are_written_as_json_dumps_does() -> None:
    rng = np.random.default_rng(10)
    states = [random_state(rng, special=False) for _ in range(40)]
    states[3] = replace(states[3], t=math.nan)
    states[10] = replace(states[10], v_x=math.inf, q=np.array([-math.inf] + [0.0] * 7))
    states[39] = replace(states[39], dq=np.array([math.nan] * 8))
    messages = encode_json_batch(states)
    for i in (3, 10, 39):
        assert messages[i] == reference_json(states[i])  # NaN, Infinity, -Infinity literals
    for message, state in zip(messages, states, strict=True):
        assert_decodes_like_reference(message, state)


def test_batch_odd_values_read_back_like_the_reference() -> None:
    """Numpy scalars, other dtypes, lists, strided views, wrong lengths, odd sources: alone
    and mixed into a batch of ordinary states, each reads back as the reference does."""
    rng = np.random.default_rng(11)
    base = random_state(rng, special=False)
    odd = [
        replace(base, eps=np.float64(0.25)), replace(base, v_y=np.float32(0.1)),
        replace(base, omega=3), replace(base, v_x=True),  # type: ignore[arg-type]
        replace(base, dq=list(range(8))), replace(base, q=np.arange(8)),  # type: ignore[arg-type]
        replace(base, base=np.array([0.1, 0.2, 0.3], dtype=np.float32)),
        replace(base, p_world_ee=np.arange(12.0)[::4]),  # a strided view
        replace(base, e_p=np.arange(6.0).reshape(3, 2)[:, 1]),
        replace(base, e_o=np.zeros(4)), replace(base, q=np.zeros(7)),  # wrong lengths
        replace(base, eps_source=None), replace(base, eps_source=["reach"]),  # type: ignore[arg-type]
        replace(base, eps_source="\u00e9\u20ac\n\"'"), replace(base, t=2**70),  # type: ignore[arg-type]
    ]
    for state in odd:
        (message,) = encode_json_batch([state])
        assert_decodes_like_reference(message, state)
    ordinary = [random_state(rng, special=True) for _ in range(60)]
    unencodable = replace(base, q_world_ee=np.zeros((4, 1)))  # the reference raises: so do we
    with pytest.raises(TypeError):
        reference_json(unencodable)
    with pytest.raises(TypeError):
        encode_json_batch([*ordinary, unencodable])
    for state in odd:
        batch = [*ordinary[:30], state, *ordinary[30:]]
        for message, s in zip(encode_json_batch(batch), batch, strict=True):
            assert_decodes_like_reference(message, s)


def test_batch_of_ordinary_states_needs_no_per_state_encoding(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """States as the simulation makes them take the batch path: the per-state reference
    encoding is only called for the states with a non-finite value."""
    rng = np.random.default_rng(12)
    states = [random_state(rng, special=True) for _ in range(100)]
    states[42] = replace(states[42], e_o=np.array([0.0, math.nan, 0.0]))
    expected = [reference_json(s) for s in states]
    calls: list[float] = []
    original = StepState.to_json_bytes

    def spy(self: StepState) -> bytes:
        calls.append(self.t)
        return original(self)

    monkeypatch.setattr(StepState, "to_json_bytes", spy)
    messages = encode_json_batch(states)
    assert calls == [states[42].t]
    assert messages[42] == expected[42]


def test_subclass_overriding_to_json_dict_is_encoded_through_it() -> None:
    @dataclasses.dataclass(frozen=True)
    class Tagged(StepState):
        def to_json_dict(self) -> dict[str, object]:
            return {**super().to_json_dict(), "eps_source": "tagged"}

    rng = np.random.default_rng(13)
    states = [random_state(rng, special=False) for _ in range(5)]
    fields = {f.name: getattr(states[2], f.name) for f in dataclasses.fields(StepState)}
    states[2] = Tagged(**fields)
    messages = encode_json_batch(states)
    assert json.loads(messages[2])["eps_source"] == "tagged"
    assert json.loads(messages[1])["eps_source"] == states[1].eps_source


def _validate(value: object, schema: dict[str, object], where: str = "$") -> None:
    """A validator for the JSON-Schema keywords state_json_schema uses (and no others)."""
    known = {"$schema", "title", "type", "properties", "required", "items", "minItems", "maxItems"}
    assert set(schema) <= known, set(schema) - known
    kind = schema.get("type")
    if kind == "object":
        assert isinstance(value, dict), where
        for key in schema.get("required", []):  # type: ignore[attr-defined]
            assert key in value, f"{where}: missing {key}"
        for key, sub in schema.get("properties", {}).items():  # type: ignore[attr-defined]
            if key in value:
                _validate(value[key], sub, f"{where}.{key}")
    elif kind == "array":
        assert isinstance(value, list), where
        assert schema.get("minItems", 0) <= len(value) <= schema.get("maxItems", 10**9), where  # type: ignore[operator]
        for i, item in enumerate(value):
            _validate(item, schema["items"], f"{where}[{i}]")  # type: ignore[arg-type]
    elif kind == "number":
        assert isinstance(value, (int, float)) and not isinstance(value, bool), where
        assert math.isfinite(value), where
    elif kind == "string":
        assert isinstance(value, str), where
    else:
        raise AssertionError(f"{where}: unknown type {kind!r}")


def test_batch_messages_are_valid_per_the_schema() -> None:
    rng = np.random.default_rng(14)
    states = [random_state(rng, special=True) for _ in range(200)]
    schema = state_json_schema()
    for message in encode_json_batch(states):
        data = json.loads(message)
        _validate(data, schema)
        assert set(data) == set(schema["properties"])  # no other keys either


def test_json_round_trip_is_exact_through_a_recording(tmp_path: Path) -> None:
    rng = np.random.default_rng(8)
    states = [random_state(rng, special=True) for _ in range(300)]
    states = [replace(s, t=i * 1e-3) for i, s in enumerate(states)]  # log times in order
    states.append(replace(states[-1], t=1.0, v_y=math.nan, q=np.array([math.nan] + [0.0] * 7)))
    with Recorder(tmp_path / "rt.mcap", {}) as rec:
        for s in states:
            rec.write(s)
    back = read_recording(tmp_path / "rt.mcap", validate=False).states  # every state as written
    assert len(back) == len(states)
    for a, b in zip(states, back, strict=True):
        for f in dataclasses.fields(StepState):
            x, y = getattr(a, f.name), getattr(b, f.name)
            assert (x == y) if isinstance(x, str) else same_bits(x, y), f.name


def test_the_batch_encoder_writes_the_times_it_is_given() -> None:
    """The recorder's ``t`` (time since the start) replaces each state's own, on the fast
    path and on the state-by-state one (a non-finite value sends a state there)."""
    states = [StepState(t=100.0 + k, eps=0.5, v_x=k) for k in range(5)]
    states[3] = StepState(t=103.0, v_x=float("nan"))
    times = [k / 1000 for k in range(5)]
    got = [json.loads(m) for m in encode_json_batch(states, times)]
    assert [g["t"] for g in got] == times
    assert [g["v_x"] for g in got][:3] == [0.0, 1.0, 2.0] and math.isnan(got[3]["v_x"])
    with pytest.raises(ValueError, match="need 5 times"):
        encode_json_batch(states, times[:4])
