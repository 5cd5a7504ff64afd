"""The offline HTML export: the pose it plays is the recorded one, it plays from file://
without any network request, and bad input fails in one line without leaving a file."""

from __future__ import annotations

import base64
import io
import math
import os
import re
from pathlib import Path
from typing import Any

import msgspec
import numpy as np
import pytest
import zstandard
from _robots import HAS_ERD, record_reach
from test_app_browser import (  # noqa: F401  (launch: the browser fixture)
    _MAIN_CANVAS_JS,
    _dismiss_notifications,
    _wait_until,
    launch,
)

from mmteleop.cli import main
from mmteleop.io import read_recording
from mmteleop.io.clip import Clip, session_time
from mmteleop.runtime.commands import SetEps, SetTarget, StartRecording, StopRecording
from mmteleop_app.html_export import HUD_HEIGHT, export_camera

needs_erd = pytest.mark.skipif(not HAS_ERD,
                               reason='needs the robots extra: pip install -e ".[robots]"')

EE_NODE = "/ee"
"""The end of the robot's node path in viser's scene (the URDF's operating-end link)."""


def _record(path: Path, seconds: float = 4.0, rate: float = 100.0) -> Path:
    """A served-style recording: the target jumps 0.6 m away and ε = 0.5, so both the
    platform and the arm move."""
    from mmteleop.runtime import ControlLoop

    loop = ControlLoop(rate=rate)
    out = loop.call(StartRecording(path))
    loop.call(SetEps(0.5))
    loop.call(SetTarget(loop.latest.p_world_ee + np.array([0.5, 0.35, -0.1])))
    for _ in range(int(seconds * rate)):
        loop.step_once()
    loop.call(StopRecording())
    return out


@pytest.fixture(scope="module")
def exported(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    folder = tmp_path_factory.mktemp("html")
    rec = _record(folder / "run.mcap")
    out = folder / "demo.html"
    assert main(["export", str(rec), "--html", str(out), "--title", "A <demo>"]) == 0
    return rec, out


def decode_scene(html: str) -> dict[str, Any]:
    """The scene viser embedded in ``html``: ``{"durationSeconds", "messages": [(t, msg)]}``
    (the layout of ``viser.infra.StateSerializer.serialize``)."""
    match = re.search(r'window\.__VISER_EMBED_DATA__="([A-Za-z0-9+/=]*)"', html)
    assert match is not None, "no embedded scene"
    raw = base64.b64decode(match.group(1))
    size = int.from_bytes(raw[:8], "little")
    inner = zstandard.ZstdDecompressor().decompress(raw[8:], max_output_size=size)
    n = int.from_bytes(inner[:8], "little")
    return msgspec.msgpack.decode(inner[8:8 + n])


def _rot(wxyz: Any) -> np.ndarray:
    w, x, y, z = (float(v) for v in wxyz)
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ])


def scene_pose_at(scene: dict[str, Any], t: float, node_suffix: str) -> np.ndarray:
    """World pose (4, 4) of the node ending in ``node_suffix`` after playing the scene's
    messages up to playback time ``t``: the product of its ancestors' local poses."""
    pos: dict[str, np.ndarray] = {}
    rot: dict[str, np.ndarray] = {}
    for when, msg in scene["messages"]:
        if when > t:
            break
        if msg["type"] == "SetPositionMessage":
            pos[msg["name"]] = np.asarray(msg["position"], float)
        elif msg["type"] == "SetOrientationMessage":
            rot[msg["name"]] = _rot(msg["wxyz"])
    (name,) = [n for n in set(pos) | set(rot) if n.endswith(node_suffix)]
    T = np.eye(4)
    parts = name.strip("/").split("/")
    for k in range(1, len(parts) + 1):  # '' (viser's z-up to three.js turn) left out
        prefix = "/" + "/".join(parts[:k])
        local = np.eye(4)
        local[:3, :3] = rot.get(prefix, np.eye(3))
        local[:3, 3] = pos.get(prefix, np.zeros(3))
        T = T @ local
    return T


def test_played_pose_is_the_recorded_pose(exported: tuple[Path, Path]) -> None:
    rec_path, html_path = exported
    rec = read_recording(rec_path)
    scene = decode_scene(html_path.read_text(encoding="utf-8"))
    t = session_time(np.array([s.t for s in rec.states]))
    assert scene["durationSeconds"] == pytest.approx(math.floor(t[-1] * 30) / 30, abs=1e-9)
    moved = 0.0
    for frame in (15, 51, 96):
        # Frames are 1/30 s apart; half-way to the next one the page shows `frame`: the
        # last state recorded at or before the frame's time.
        frame_t, when = frame / 30, (frame + 0.5) / 30
        state = rec.states[int(np.searchsorted(t, frame_t + 1e-9, side="right")) - 1]
        T = scene_pose_at(scene, when, EE_NODE)
        # Pinocchio's recorded end-effector against viser's composed URDF frames.
        np.testing.assert_allclose(T[:3, 3], state.p_world_ee, atol=2e-5)
        R_rec = _rot(state.q_world_ee)
        assert np.abs(T[:3, :3] - R_rec).max() < 1e-4
        base = scene_pose_at(scene, when, "/base_link")
        np.testing.assert_allclose(base[:2, 3], state.base[:2], atol=1e-6)
        assert math.atan2(base[1, 0], base[0, 0]) == pytest.approx(state.base[2], abs=1e-6)
        moved = max(moved, float(np.linalg.norm(state.p_world_ee - rec.states[0].p_world_ee)))
    assert moved > 0.1  # the check compares poses that change


def test_export_is_one_offline_page_with_its_title(exported: tuple[Path, Path]) -> None:
    text = exported[1].read_text(encoding="utf-8")
    assert "<title>A &lt;demo&gt;</title>" in text
    # No address a browser would fetch: only XML namespaces are absolute URLs.
    urls = set(re.findall(r"""(?:src|href)\s*=\s*["']([^"']+)""", text))
    assert all(u.startswith(("data:", "#", "blob:")) for u in urls), urls


def test_hud_label_shows_time_eps_and_shares(exported: tuple[Path, Path]) -> None:
    scene = decode_scene(exported[1].read_text(encoding="utf-8"))
    texts = [m["updates"]["text"] for _, m in scene["messages"]
             if m["type"] == "SceneNodeUpdateMessage" and m["name"] == "/hud"
             and "text" in m.get("updates", {})]
    assert texts[0].startswith("t =   0.0 s   ε = 0.50   platform")
    assert any(x.startswith("t =   3.0 s") for x in texts)


@pytest.mark.parametrize("size", [(900, 600), (1280, 720)], ids=lambda s: f"{s[0]}x{s[1]}")
def test_hud_label_of_a_page_recording_is_in_view(exported: tuple[Path, Path],
                                                  size: tuple[int, int]) -> None:
    """Issue 25, item 7: a short page recording (the robot framed closely) had its label
    above the view. Wherever the label is anchored during the clip, it and a line of
    text above it project inside the view of the camera the export starts with
    (:func:`export_camera`), with room to spare."""
    scene = decode_scene(exported[1].read_text(encoding="utf-8"))
    rec = read_recording(exported[0])
    clip = Clip.of(rec.states)
    view = export_camera([rec.states[int(i)] for i in clip.indices])
    anchors = [np.asarray(m["position"], float) for _, m in scene["messages"]
               if m["type"] == "SetPositionMessage" and m["name"] == "/hud"]
    assert anchors and all(a[2] == HUD_HEIGHT for a in anchors)
    w, h = size
    for a in anchors:
        x, y = _project(view, a, w, h)
        assert 0.1 * w < x < 0.9 * w and 0.12 * h < y < 0.9 * h, (a, x, y)


def test_long_recording_is_capped(tmp_path: Path) -> None:
    from mmteleop.io import Recording
    from mmteleop.state import StepState
    from mmteleop_app.html_export import export_html

    # 10 minutes at 200 Hz of a slowly turning arm: the frame cap lowers the rate.
    n = 600 * 200
    states = tuple(StepState(t=k / 200, eps=0.5, q=np.full(8, 0.3 * math.sin(k / 2000)),
                             base=np.array([0.0, 0.0, k / 20000]))
                   for k in range(0, n + 1, 20))  # 10 Hz is enough for this check
    rec = Recording(path=tmp_path / "long.mcap", metadata={}, states=states, truncated=False)
    out = export_html(rec, tmp_path / "long.html", max_frames=1200)
    assert out.n_frames == 1200
    assert out.fps == pytest.approx(1199 / 600.0)
    assert out.n_bytes < 3_000_000


@pytest.mark.parametrize("case", ["corrupt", "empty", "no-states", "unwritable", "order",
                                  "past-end", "folder"])
def test_bad_input_fails_in_one_line_without_a_file(
    case: str, tmp_path: Path, exported: tuple[Path, Path], capsys: pytest.CaptureFixture[str]
) -> None:
    rec = exported[0]
    out = tmp_path / "out.html"
    args = ["export", str(rec), "--html", str(out)]
    if case == "corrupt":
        bad = tmp_path / "bad.mcap"
        bad.write_bytes(b"\x89MCAP0\r\n" + bytes(range(256)) * 4)
        args[1] = str(bad)
    elif case == "empty":
        (tmp_path / "empty.mcap").write_bytes(b"")
        args[1] = str(tmp_path / "empty.mcap")
    elif case == "no-states":
        from mmteleop.io import Recorder

        with Recorder(tmp_path / "none.mcap", {}):
            pass
        args[1] = str(tmp_path / "none.mcap")
    elif case == "unwritable":
        locked = tmp_path / "locked"
        locked.mkdir()
        locked.chmod(0o500)
        # root writes anywhere it may chmod: sysfs takes no new file, even from root
        out = Path("/sys/out.html") if os.geteuid() == 0 else locked / "out.html"
        args[3] = str(out)
    elif case == "order":
        args += ["--start", "3", "--end", "1"]
    elif case == "past-end":
        args += ["--start", "60"]
    elif case == "folder":
        out = tmp_path
        args[3] = str(out)
    before = sorted(p.name for p in tmp_path.rglob("*"))
    assert main(args) == 1
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and err.startswith("mmteleop export: error: "), err
    if case != "folder":
        assert not out.exists()
    assert sorted(p.name for p in tmp_path.rglob("*")) == before  # no partial file
    if case == "unwritable":
        (tmp_path / "locked").chmod(0o700)


@pytest.fixture(scope="module")
def tiago_exported(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    """A 3.5-s TIAGo recording (the base drives 0.3 m ahead) exported through the CLI."""
    if not HAS_ERD:
        pytest.skip('needs the robots extra: pip install -e ".[robots]"')
    folder = tmp_path_factory.mktemp("tiago_html")
    rec = record_reach("tiago", folder / "tiago.mcap")
    out = folder / "tiago.html"
    assert main(["export", str(rec), "--html", str(out)]) == 0
    return rec, out


@needs_erd
def test_tiago_plays_its_meshes_at_the_recorded_pose(tiago_exported: tuple[Path, Path]) -> None:
    rec_path, html_path = tiago_exported
    rec = read_recording(rec_path)
    scene = decode_scene(html_path.read_text(encoding="utf-8"))
    glb = {m["name"] for _, m in scene["messages"] if m["type"] == "GlbMessage"}
    # TIAGo's URDF meshes, as the served page sends them (not the embedded robot's boxes)
    assert any(n.endswith("/base.stl") for n in glb) and len(glb) > 40, sorted(glb)[:5]
    t = session_time(np.array([s.t for s in rec.states]))
    for frame in (3, 45, 90):
        state = rec.states[int(np.searchsorted(t, frame / 30 + 1e-9, side="right")) - 1]
        T = scene_pose_at(scene, (frame + 0.5) / 30, "/arm_tool_link")
        np.testing.assert_allclose(T[:3, 3], state.p_world_ee, atol=2e-5)
        assert np.abs(T[:3, :3] - _rot(state.q_world_ee)).max() < 1e-4
    assert float(np.linalg.norm(rec.states[-1].base[:2] - rec.states[0].base[:2])) > 0.25


@needs_erd
def test_tiago_label_gives_shares_summing_to_100(tiago_exported: tuple[Path, Path]) -> None:
    scene = decode_scene(tiago_exported[1].read_text(encoding="utf-8"))
    texts = [m["updates"]["text"] for _, m in scene["messages"]
             if m["type"] == "SceneNodeUpdateMessage" and m["name"] == "/hud"
             and "text" in m.get("updates", {})]
    assert texts[0] == ("t =   0.0 s   ε = 0.00   platform 100 %   torso   0 %   arm   0 %"
                        "   (activations 1.00 / 0.00 / 0.00)"), texts[0]
    for text in texts:
        shares = [int(x) for x in re.findall(r"(\d+) %", text)]
        assert len(shares) == 3 and sum(shares) == 100, text


@needs_erd
def test_tint_markers_follow_eps_per_section(tiago_exported: tuple[Path, Path]) -> None:
    """ε = 0 throughout the clip: the ring is the platform's blue, every joint marker
    (torso and arm) the frozen grey."""
    from mmteleop.io.recorded_robot import FROZEN_RGB, PLATFORM_RGB

    scene = decode_scene(tiago_exported[1].read_text(encoding="utf-8"))
    colours: dict[str, Any] = {}
    for _, m in scene["messages"]:
        if str(m.get("name", "")).endswith("/activation"):
            if "color" in m.get("props", {}):
                colours[m["name"]] = tuple(m["props"]["color"])
            if "color" in m.get("updates", {}):
                colours[m["name"]] = tuple(m["updates"]["color"])
    ring = [c for n, c in colours.items() if n == "/robot/activation"]
    spheres = [c for n, c in colours.items() if n != "/robot/activation"]
    assert ring == [PLATFORM_RGB] and len(spheres) == 8, colours
    assert set(spheres) == {FROZEN_RGB}, colours



# ------------------------------------------------------------------ in a real browser


def _project(view: Any, p_world: np.ndarray, width: float, height: float) -> tuple[float, float]:
    """Pixel (x, y) of ``p_world`` in a ``width`` x ``height`` view of camera ``view``."""
    forward = view.look_at - view.position
    forward /= np.linalg.norm(forward)
    right = np.cross(forward, [0.0, 0.0, 1.0])
    right /= np.linalg.norm(right)
    up = np.cross(right, forward)
    d = np.asarray(p_world, float) - view.position
    z = float(d @ forward)
    f = 0.5 * height / math.tan(view.fov / 2.0)
    return 0.5 * width + f * float(d @ right) / z, 0.5 * height - f * float(d @ up) / z


def _screenshot(page: Any, box: dict[str, float]) -> np.ndarray:
    from PIL import Image

    png = page.screenshot(clip=box, timeout=180_000)  # software WebGL on a loaded machine
    return np.asarray(Image.open(io.BytesIO(png)).convert("RGB"), dtype=float)


def _steady(page: Any, box: dict[str, float]) -> np.ndarray:
    """A screenshot once the (paused) page has drawn what it was sent: two in a row equal."""
    shots = [_screenshot(page, box)]

    def settled() -> bool:
        shots.append(_screenshot(page, box))
        return bool(np.abs(shots[-1] - shots[-2]).max() == 0.0)

    assert _wait_until(settled, timeout=240.0)
    return shots[-1]


def _seek(page: Any, box_input: Any, t: float) -> None:
    """Type ``t`` into viser's playback clock (the page is paused: while it plays, each
    frame rewrites the box under the keystrokes)."""
    box_input.fill(f"{t:g}")
    box_input.press("Enter")
    assert _wait_until(lambda: box_input.input_value() == f"{t:.1f}", timeout=30.0)


def _open_offline(launch: Any, html_path: Path) -> tuple[Any, Any, list[str], list[str]]:  # noqa: F811
    """The page of ``html_path`` from ``file://``, every other request aborted, once it
    plays (its clock moves on): (page, playback clock, requests made, requests blocked)."""
    page = launch().new_page(viewport={"width": 900, "height": 600})
    page.set_default_timeout(60_000)
    requests: list[str] = []
    blocked: list[str] = []
    page.on("request", lambda r: requests.append(r.url))

    def guard(route: Any) -> None:
        if route.request.url.startswith("file:"):
            route.continue_()
        else:
            blocked.append(route.request.url)
            route.abort()

    page.route("**/*", guard)
    page.goto(html_path.resolve().as_uri(), timeout=120_000)
    page.wait_for_function(_MAIN_CANVAS_JS + " >= 0", timeout=120_000)
    clock = page.locator(".mantine-NumberInput-root input").first
    clock.wait_for(timeout=120_000)
    _dismiss_notifications(page, wait=2.0)

    # It plays: the displayed time moves on.
    first = float(clock.input_value())
    assert _wait_until(lambda: clock.input_value() not in ("", f"{first:.1f}"), timeout=60.0)
    return page, clock, requests, blocked


def _paused_shots(page: Any, clock: Any, times: tuple[float, ...]
                  ) -> list[np.ndarray]:
    """Pause, then one steady screenshot of the 3D view at each playback time."""
    page.keyboard.press("Space")  # pause (viser's playback shortcut)
    canvas = page.locator("canvas").nth(page.evaluate(_MAIN_CANVAS_JS))
    box = canvas.bounding_box()
    assert box is not None
    shots = []
    for t in times:
        _seek(page, clock, t)
        shots.append(_steady(page, box))
    assert shots[0].reshape(-1, 3).std(axis=0).max() > 10.0  # the canvas draws something
    return shots


def _boxes(view: Any, points: Any, shape: tuple[int, ...], r: int) -> np.ndarray:
    """A mask of ``shape`` (h, w): squares of ``2 r`` px around ``points`` projected."""
    h, w = shape[:2]
    mask = np.zeros((h, w), bool)
    for p in points:
        x, y = _project(view, p, w, h)
        mask[max(0, int(y) - r):max(0, int(y) + r), max(0, int(x) - r):max(0, int(x) + r)] = True
    return mask


def test_page_plays_offline_in_chromium(launch: Any, exported: tuple[Path, Path]) -> None:  # noqa: F811
    rec_path, html_path = exported
    page, clock, requests, blocked = _open_offline(launch, html_path)
    times = (0.3, 3.6)
    shots = _paused_shots(page, clock, times)

    # Where the robot is (its platform and gripper at either time, projected with the
    # export's camera) the two frames differ; far from it they hardly do.
    rec = read_recording(rec_path)
    clip = Clip.of(rec.states)
    view = export_camera([rec.states[int(i)] for i in clip.indices])
    diff = np.abs(shots[0] - shots[1]).max(axis=2) > 30.0
    points = []
    for t in times:
        s = rec.states[clip.indices[int(t * 30)]]
        points += [np.array([s.base[0], s.base[1], 0.3]), s.p_world_ee]
    near = _boxes(view, points, diff.shape, 60)
    assert diff[near].mean() > 0.05, diff[near].mean()
    assert diff[near].mean() > 5 * diff[~near].mean(), (diff[near].mean(), diff[~near].mean())
    page.close()
    assert blocked == [], blocked
    assert all(u.startswith(("file:", "data:", "blob:")) for u in requests), requests


@needs_erd
def test_tiago_meshes_are_on_screen_offline(launch: Any,  # noqa: F811
                                            tiago_exported: tuple[Path, Path]) -> None:
    """TIAGo's meshes are drawn where the robot is: around its head and its base body
    (mesh only, away from the activation markers) the frames at 0.1 s and 3.0 s differ
    (the base drove 0.25 m); outside the robot's whole extent they hardly do."""
    from mmteleop.io.recorded_robot import recorded_description
    from mmteleop.io.video_robot import DescribedRobotMesh

    rec_path, html_path = tiago_exported
    page, clock, requests, blocked = _open_offline(launch, html_path)
    times = (0.1, 3.0)
    shots = _paused_shots(page, clock, times)

    rec = read_recording(rec_path)
    robot = DescribedRobotMesh(recorded_description(rec.metadata), budget=100)  # poses only
    clip = Clip.of(rec.states)
    view = export_camera([rec.states[int(i)] for i in clip.indices])
    diff = np.abs(shots[0] - shots[1]).max(axis=2) > 30.0
    mesh_points, extent = [], []
    for t in times:
        s = rec.states[clip.indices[int(t * 30)]]
        links = robot.link_poses(s)
        mesh_points += [links["head_2_link"][:3, 3], links["base_link"][:3, 3] + [0, 0, 0.2]]
        extent += [T[:3, 3] for T in links.values()]
        extent += [np.array([s.base[0] + dx, s.base[1] + dy, 0.0])  # the activation ring
                   for dx in (-0.55, 0.55) for dy in (-0.55, 0.55)]
        extent += [s.p_world_target]
    near = _boxes(view, mesh_points, diff.shape, 35)
    h, w = diff.shape
    xy = np.array([_project(view, p, w, h) for p in extent])
    lo, hi = xy.min(axis=0) - 60, xy.max(axis=0) + 60
    far = np.ones_like(diff)
    far[max(0, int(lo[1])):max(0, int(hi[1])), max(0, int(lo[0])):max(0, int(hi[0]))] = False
    assert far.mean() > 0.2  # there is an elsewhere to compare with
    assert diff[near].mean() > 0.1, diff[near].mean()
    assert diff[near].mean() > 5 * diff[far].mean(), (diff[near].mean(), diff[far].mean())
    page.close()
    assert blocked == [], blocked
    assert all(u.startswith(("file:", "data:", "blob:")) for u in requests), requests
