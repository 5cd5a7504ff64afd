"""mmteleop_app.status: the live page's status texts and recording file names."""

from __future__ import annotations

from typing import Any

from mmteleop_app.status import MAX_FILE_NAME, format_bytes, role_text, sanitize_file_name


def test_format_bytes() -> None:
    assert format_bytes(0) == "0 B"
    assert format_bytes(999) == "999 B"
    assert format_bytes(1234567) == "1.2 MB"
    assert format_bytes(5 * 10**12) == "5000.0 GB"


def test_file_names_from_the_page_are_plain_mcap_names() -> None:
    assert sanitize_file_name("run 1", "d.mcap") == "run_1.mcap"
    assert sanitize_file_name("../../etc/passwd", "d.mcap") == "passwd.mcap"
    assert sanitize_file_name("C:\\x\\y.mcap", "d.mcap") == "y.mcap"
    assert sanitize_file_name("...", "d.mcap") == "d.mcap"
    long = sanitize_file_name("a" * 500, "d.mcap")
    assert long.endswith(".mcap") and len(long) <= MAX_FILE_NAME


def test_role_text() -> None:
    assert role_text(True, False, True, 3).startswith("**You are the operator.**")
    assert "operator token" in role_text(False, True, True, None)
    assert "operator token" not in role_text(False, True, False, None)
    assert "another browser is operating" in role_text(False, False, False, 4)
    assert "4" not in role_text(False, False, False, 4)  # a client number means nothing


def test_activation_text_splits_the_work_into_shares_that_sum_to_100() -> None:
    import re

    from mmteleop.weighting import section_activation, section_shares
    from mmteleop_app.status import activation_text

    act = section_activation(0.6)
    text = activation_text(section_shares(0.6), act)
    shown = [int(v) for v in re.findall(r"(?:platform|arm) (\d+) %", text)]
    assert shown == [32, 68] and sum(shown) == 100
    assert "Activations: platform 0.28, arm 0.60" in text  # the raw values, in the tooltip
    assert 'style="width:32%' in text and 'style="width:68%' in text  # the bar
    # Rounding never makes them add to 99 or 101.
    for eps in (0.05, 0.33, 0.5, 0.77, 0.95):
        text = activation_text(section_shares(eps), section_activation(eps))
        assert sum(int(v) for v in re.findall(r"(?:platform|arm) (\d+) %", text)) == 100


def test_watching_text_says_who_operates() -> None:
    from mmteleop_app.status import watching_text

    assert watching_text(False, 8) == "Another browser is operating; you are watching."
    assert "Take control" in watching_text(True, None)


def test_loop_text_shows_recent_rates_and_keeps_the_totals_in_the_tooltip() -> None:
    from mmteleop.runtime import LoopStats
    from mmteleop_app.status import stats_text

    stats = LoopStats(rate_target=1000.0, rate_achieved=998.0, step_median_ms=0.02,
                      step_p99_ms=0.1, late_steps=10085, dropped_steps=10195,
                      steps=2_000_000, window_s=2.0, recent_s=60.0, on_time=0.992,
                      dropped_share=0.0005)
    text = stats_text(stats, 12.0, False, 2, "SCHED_OTHER", None)
    assert "on time **99.2 %** · dropped 0.1 % (last 60 s)" in text
    assert "late 10085" not in text  # no alarming raw counters in the line ...
    assert 'title="Since start: 2000000 steps; 10085 late' in text  # ... but on hover
    assert "10195 deadlines dropped" in text


def test_k_section_shares_add_up_to_100() -> None:
    from mmteleop_app.status import sections_text, shares_percent

    for acts in ([0.28, 0.60], [1.0, 1.0, 1.0], [0.1, 0.0, 0.7, 0.2], [0.0, 0.0, 0.0],
                 [1 / 3, 1 / 3, 1 / 3], [0.005, 0.005, 0.99]):
        shares = shares_percent(acts)
        assert sum(shares) == 100 and all(s >= 0 for s in shares)
        total = sum(acts) or 1.0
        for s, a in zip(shares, acts):  # within rounding of the exact share
            assert abs(s - 100 * a / total) < 1.0 or sum(acts) == 0
    text = sections_text(["platform", "torso", "arm"], [0.5, 0.25, 0.25])
    assert "platform 50 %" in text and "torso 25 %" in text and "0.50 / 0.25 / 0.25" in text


def test_a_recording_left_with_the_offered_name_is_named_after_its_start(
    tmp_path: Any, monkeypatch: Any
) -> None:
    """Issue 25: the offered name was the page-load time; a recording started an hour
    later must carry the time it started. A name the user typed is kept."""
    from types import SimpleNamespace

    from mmteleop_app.controls import record
    from mmteleop_app.controls.record import start_recording
    from mmteleop_app.status import is_default_file_name

    monkeypatch.setattr(record, "default_file_name", lambda: "session-20261222-050000.mcap")

    from mmteleop.runtime.commands import StartRecording

    started: list[Any] = []
    loop = SimpleNamespace()
    # The page as the Record folder sees it (nobody operates, no device: the recording's
    # device metadata is empty).
    app = SimpleNamespace(loop=loop, recordings_dir=tmp_path, recordings_dir_explicit=True,
                          refresh_roles=lambda: None, seat=SimpleNamespace(operator=None),
                          views={}, input_map=SimpleNamespace(describe=lambda: {}))
    offered = SimpleNamespace(value="session-20000101-000000.mcap")  # at page load

    def send(key: str, request: Any, answered: Any = None) -> None:
        from concurrent.futures import Future

        assert isinstance(request, StartRecording)
        started.append(request.path)
        fut: Future[Any] = Future()  # the request answered at once, as by the loop
        fut.set_result(request.path)
        if answered is not None:
            answered(fut, True)

    view = SimpleNamespace(app=app, file_name=offered, notify=lambda *a, **k: None,
                           requests=SimpleNamespace(send=send))
    start_recording(view)  # type: ignore[arg-type]
    (path,) = started
    assert path.name == "session-20261222-050000.mcap"  # the time it started
    view.file_name.value = "my-demo.mcap"
    start_recording(view)  # type: ignore[arg-type]
    assert started[-1].name == "my-demo.mcap"
    assert not is_default_file_name("session-1.mcap")
