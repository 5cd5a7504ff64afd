"""Robot descriptions (TOML): the keys of docs/robots.md and their one-line errors."""

from __future__ import annotations

from pathlib import Path

import pytest
from _robots import HAS_ERD, arm_urdf, write_holonomic_arm

from mmteleop.exceptions import ParamsError
from mmteleop.robot.description import load_description
from mmteleop.robot.shipped import embedded_description, robot_description
from mmteleop.robot.urdf_joints import read_urdf_info


def _toml(folder: Path, body: str) -> Path:
    (folder / "gen_arm.urdf").write_text(arm_urdf(6), encoding="utf-8")
    path = folder / "robot.toml"
    path.write_text(body, encoding="utf-8")
    return path


GOOD = '''urdf = "gen_arm.urdf"
frame = "tool"
[base]
kind = "holonomic"
[[section]]
joints = ["j1", "j2", "j3"]
[[section]]
joints = ["j4", "j5", "j6"]
'''


def test_a_generated_description_loads(tmp_path: Path) -> None:
    d = load_description(write_holonomic_arm(tmp_path))
    assert d.input_names == ("v_x", "v_y", "omega", "j1", "j2", "j3", "j4", "j5", "j6")
    assert d.section_sizes == (3, 6) and d.locked == ()
    # defaults: the URDF's velocity attributes, else the served base defaults
    assert d.velocity_limits[:3] == (1.0, 1.0, 1.5)
    assert d.velocity_limits[3:] == pytest.approx([1.6, 1.7, 1.8, 1.9, 2.0, 2.1])


def test_three_sections_and_locked_rest(tmp_path: Path) -> None:
    body = GOOD.replace('joints = ["j4", "j5", "j6"]', 'joints = ["j4", "j5"]')
    d = load_description(_toml(tmp_path, body))
    assert d.section_sizes == (3, 3, 2) and d.locked == ("j6",)
    assert [s.name for s in d.all_sections] == ["platform", "section 1", "section 2"]


@pytest.mark.parametrize(("change", "key", "expected"), [
    (('"j3"]', '"j3", "nope"]'), "section[0].joints", "joints of the URDF ['j1'"),
    (('kind = "holonomic"', 'kind = "hover"'), "base.kind", "one of skid-steer"),
    (('frame = "tool"', 'frame = "hand"'), "frame", "a link of the URDF"),
    (('kind = "holonomic"', 'kind = "holonomic"\na = 0.2'), "base.a", "0 (only a skid-steer"),
    (('frame = "tool"', 'frame = "tool"\ncolour = 1'), "(top level)", "keys name, urdf"),
    (('"j4", "j5", "j6"]', '"j4", "j5", "j3"]'), "section", "each joint in one section"),
    (('frame = "tool"', 'frame = "tool"\n[home]\nj1 = 9.0'), "home.j1", "a value in [-2.9"),
    (('urdf = "gen_arm.urdf"', 'urdf = "missing.urdf"'), "urdf", "an existing file"),
    (('frame = "tool"', 'frame = "tool"\nweighting = "random"'), "weighting", "one of"),
])
def test_errors_are_one_line_naming_file_and_key(
    tmp_path: Path, change: tuple[str, str], key: str, expected: str
) -> None:
    path = _toml(tmp_path, GOOD.replace(*change))
    with pytest.raises(ParamsError) as info:
        load_description(path)
    message = str(info.value)
    assert "\n" not in message
    assert str(path) in message and f"key {key!r}" in message and expected in message


def test_activation_tables_are_checked(tmp_path: Path) -> None:
    ok = GOOD.replace('joints = ["j1", "j2", "j3"]',
                      'joints = ["j1", "j2", "j3"]\nactivation = [[0, 0.5], [1, 0.5]]')
    assert load_description(_toml(tmp_path, ok)).sections[0].activation == ((0, 0.5), (1, 0.5))
    bad = ok.replace("[[0, 0.5], [1, 0.5]]", "[[0.2, 0.5], [1, 1.5]]")
    with pytest.raises(ParamsError, match="section\\[0\\].activation"):
        load_description(_toml(tmp_path, bad))


def test_not_toml_and_not_urdf(tmp_path: Path) -> None:
    bad = tmp_path / "x.toml"
    bad.write_text("urdf = [", encoding="utf-8")
    with pytest.raises(ParamsError, match="cannot read robot description"):
        load_description(bad)
    (tmp_path / "y.urdf").write_text("<nope/>", encoding="utf-8")
    with pytest.raises(ParamsError, match="not a URDF"):
        read_urdf_info(tmp_path / "y.urdf")


def test_unknown_robot_name() -> None:
    with pytest.raises(ParamsError, match="unknown robot 'r2d2'.*embedded"):
        robot_description("r2d2")


def test_embedded_description_matches_the_simulation_home() -> None:
    from mmteleop.sim.simulation import home_configuration

    d = embedded_description()  # assets/robots/embedded.toml
    assert tuple(d.home_map[j] for j in d.joints) == (1.84, 0.7, -0.35, 0.45, -1.55, 0.25,
                                                     0.75, -0.15)
    assert tuple(home_configuration()) == (0.0, 0.0, 0.0, *(d.home_map[j] for j in d.joints))
    assert d.input_names[:2] == ("v_x", "omega") and d.section_sizes == (2, 8)


@pytest.mark.skipif(not HAS_ERD, reason='needs pip install -e ".[robots]"')
@pytest.mark.parametrize(("name", "sizes"), [("tiago", (2, 1, 7)), ("pr2", (3, 1, 7))])
def test_shipped_robots(name: str, sizes: tuple[int, ...]) -> None:
    d = robot_description(name)
    assert d.section_sizes == sizes
    assert all(v > 0 for v in d.velocity_limits)


def test_missing_extra_is_one_line(monkeypatch: pytest.MonkeyPatch) -> None:
    import importlib.metadata

    def missing(name: str) -> None:
        raise importlib.metadata.PackageNotFoundError(name)

    monkeypatch.setattr(importlib.metadata, "distribution", missing)
    with pytest.raises(ParamsError, match=r'pip install -e "\.\[robots\]"'):
        robot_description("tiago")
