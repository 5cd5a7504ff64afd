"""States as rows (mmteleop.state_rows): packed bytes are the ring's rows, and the JSON
encoded from rows is the JSON of the states themselves."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from mmteleop.runtime.state_ring import pack_state, state_width
from mmteleop.sim.scenario import paper_scenario, run_scenario
from mmteleop.state import StepState, encode_json_batch
from mmteleop.state_rows import RowBlock, RowPacker, joints_of


@pytest.fixture(scope="module")
def states() -> list[StepState]:
    run = list(run_scenario(paper_scenario(), dt=0.05))
    # a non-finite value and each eps source: the encoder's slow path and the codes
    run[3] = dataclasses.replace(run[3], v_x=float("nan"), e_p=np.array([np.inf, 0.0, -0.0]))
    run[4] = dataclasses.replace(run[4], eps_source="reach")
    return run


def _block(states: list[StepState]) -> RowBlock:
    packer = RowPacker.of(StepState, 8)
    data = [packer.pack(s) for s in states]
    assert all(d is not None for d in data)
    return RowBlock.from_bytes(b"".join(d for d in data if d), StepState, 8)


def test_a_packed_row_is_the_rings_row(states: list[StepState]) -> None:
    packer = RowPacker.of(StepState, 8)
    for s in states:
        ring = np.empty(state_width(8))
        pack_state(s, ring)
        row = np.frombuffer(packer.pack(s) or b"", dtype=np.float64)
        np.testing.assert_array_equal(row, ring)  # NaN == NaN here, -0.0 kept below
        assert np.signbit(row).tolist() == np.signbit(ring).tolist()


def test_json_from_rows_is_the_json_of_the_states(states: list[StepState]) -> None:
    block = _block(states)
    assert encode_json_batch(block) == encode_json_batch(states)
    t = np.arange(len(states)) * 0.25
    assert encode_json_batch(block, t) == encode_json_batch(states, t)
    assert block.state(4).to_json_bytes() == states[4].to_json_bytes()


def test_a_row_view_reads_each_field(states: list[StepState]) -> None:
    block = _block(states)
    for view, s in zip(block, states, strict=True):
        assert view.q.tolist() == s.q.tolist() and view.eps_source == s.eps_source
        assert view.t == s.t
    assert block[-1].t == states[-1].t and len(block[2:5]) == 3
    with pytest.raises(AttributeError):
        _ = block[0].no_such_field


def test_what_a_row_cannot_hold_is_refused(states: list[StepState]) -> None:
    packer = RowPacker.of(StepState, 8)
    s = states[1]
    assert packer.pack(dataclasses.replace(s, eps_source="unknown")) is None
    assert packer.pack(dataclasses.replace(s, q=s.q[:7])) is None
    assert packer.pack(dataclasses.replace(s, q=s.q.astype(np.float32))) is None
    assert packer.pack(dataclasses.replace(s, q=list(s.q))) is None  # type: ignore[arg-type]
    assert packer.pack(dataclasses.replace(s, eps="0.5")) is None  # type: ignore[arg-type]
    assert joints_of(s, StepState) == 8
    assert joints_of(dataclasses.replace(s, q=s.q[:6], dq=s.dq[:6]), StepState) == 6


def test_a_vector_that_is_not_contiguous_is_packed_or_refused_never_misread(
        states: list[StepState]) -> None:
    packer = RowPacker.of(StepState, 8)
    s = states[1]
    strided = np.repeat(s.q, 2)[::2]  # the same values, every other element of a buffer
    assert not strided.flags.c_contiguous
    assert packer.pack(dataclasses.replace(s, q=strided)) is None
    assert packer.pack(dataclasses.replace(s, q=s.q.reshape(8, 1))) is None


def test_a_block_packed_at_once_is_its_rows_joined_or_refused(
        states: list[StepState]) -> None:
    packer = RowPacker.of(StepState, 8)
    assert packer.pack_many(states) == b"".join(packer.pack(s) or b"" for s in states)
    assert packer.pack_many(states[:1]) == packer.pack(states[0])
    s = states[5]
    for odd in (dataclasses.replace(s, eps_source="unknown"),
                dataclasses.replace(s, q=s.q[:7]),
                dataclasses.replace(s, q=s.q[:7], dq=np.append(s.dq, 0.0)),  # sizes add up
                dataclasses.replace(s, q=s.q.astype(np.float32)),
                dataclasses.replace(s, q=s.q.astype(">f8")),  # the same size, other bytes
                dataclasses.replace(s, base=np.array([1, 2, 3])),  # int64: 8 bytes each
                dataclasses.replace(s, q=np.repeat(s.q, 2)[::2]),
                dataclasses.replace(s, eps="0.5")):  # type: ignore[arg-type]
        block = [*states[:5], odd, *states[6:]]
        assert packer.pack_many(block) is None
        assert packer.pack(odd) is None
