"""io.metadata: the metadata record encoded for a recording and decoded for a reader."""

from __future__ import annotations

import json

import numpy as np
import pytest

from mmteleop.exceptions import RecordingError
from mmteleop.io.metadata import RunMetadata, decode_metadata, encode_metadata
from mmteleop.robot.joints import ARM_JOINTS, BASE_JOINTS
from mmteleop.sim.simulation import Simulation
from mmteleop.state import SCHEMA_VERSION
from mmteleop.weighting import WeightParams


def test_encode_adds_the_versions_and_converts_numpy() -> None:
    out = encode_metadata({"a": np.arange(3), "b": np.float64(0.5), "schema_version": -1})
    assert json.loads(out["a"]) == [0, 1, 2]
    assert json.loads(out["b"]) == 0.5
    assert json.loads(out["schema_version"]) == SCHEMA_VERSION  # never the caller's


@pytest.mark.parametrize("bad", [{1: "x"}, {"x": object()}])
def test_encode_refuses_what_json_cannot_hold(bad: dict) -> None:
    with pytest.raises(RecordingError):
        encode_metadata(bad)


def test_decode_keeps_undecodable_values_as_text() -> None:
    warnings: list[str] = []
    assert decode_metadata({"a": "[1, 2]", "b": "{oops"}, warnings) == {"a": [1, 2],
                                                                        "b": "{oops"}
    assert len(warnings) == 1 and "'b'" in warnings[0]


def test_a_simulation_s_metadata_decodes_to_what_it_ran_with() -> None:
    sim = Simulation()
    meta = decode_metadata(encode_metadata({**sim.metadata(), "loop": {"dt": 0.001}}), [])
    run = RunMetadata.from_metadata(meta)
    assert run.dt == 0.001
    assert run.weights == sim.controller.settings.weights
    assert run.joint_names == tuple(sim.model.joint_names)
    assert run.warnings == ()


def test_missing_or_unusable_values_fall_back_to_the_defaults() -> None:
    run = RunMetadata.from_metadata({})
    assert (run.dt, run.weights, run.joint_names) == (None, None, BASE_JOINTS + ARM_JOINTS)
    run = RunMetadata.from_metadata({"loop": {"dt": -1.0}, "weights": {"b2": "x"},
                                     "joint_names": ["a"] * 3})
    assert (run.dt, run.weights, run.joint_names) == (None, None, BASE_JOINTS + ARM_JOINTS)
    assert len(run.warnings) == 2
    assert RunMetadata.from_metadata({"weights": {"b1": 0.5}}).weights == WeightParams(b1=0.5)
