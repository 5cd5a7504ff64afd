"""Who may control: the operator token, its back-off, and server-side enforcement.

The enforcement tests talk to a real :class:`~mmteleop_app.teleop.TeleopApp` on 127.0.0.1 through
headless websocket clients (``tests/_viser_ws.py``): they send what a crafted client could
send, not only what the page's widgets allow.
"""

from __future__ import annotations

import hmac
import logging
import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from _viser_ws import WsClient, connect, uuid, wait_until
from hypothesis import given, settings
from hypothesis import strategies as st

from mmteleop.runtime import (
    OperatorAccess,
    Verdict,
    check_token_text,
    generate_token,
    is_loopback_host,
)

REPO = Path(__file__).resolve().parent.parent
TOKEN = "correct-horse-battery-staple"


class FakeClock:
    def __init__(self) -> None:
        self.now = 1000.0

    def __call__(self) -> float:
        return self.now


# ------------------------------------------------------------------ the pure access check


def test_no_token_grants_everyone() -> None:
    access = OperatorAccess(None)
    assert not access.required
    assert access.check(1, None).granted and access.check(2, "anything").granted


def test_token_check_and_exponential_backoff() -> None:
    clock = FakeClock()
    access = OperatorAccess(TOKEN, base_backoff=1.0, max_backoff=8.0, clock=clock)
    assert access.required
    d = access.check(7, "wrong")
    assert d.verdict is Verdict.WRONG_TOKEN and d.failures == 1 and d.retry_after == 1.0
    # Inside the window even the right token is refused, unchecked.
    clock.now += 0.5
    d = access.check(7, TOKEN)
    assert d.verdict is Verdict.THROTTLED and d.retry_after == pytest.approx(0.5)
    # Each further wrong try doubles the window, up to max_backoff.
    windows = []
    for _ in range(6):
        clock.now += 100.0
        windows.append(access.check(7, "wrong").retry_after)
    assert windows == [2.0, 4.0, 8.0, 8.0, 8.0, 8.0]
    # Another client is not slowed down by client 7.
    assert access.check(8, TOKEN).granted
    # The right token after the window: granted, and the record is cleared.
    clock.now += 8.0
    assert access.check(7, TOKEN).granted
    assert access.check(7, "wrong").retry_after == 1.0


def test_global_cap_gives_every_further_wrong_try_the_longest_window() -> None:
    clock = FakeClock()
    access = OperatorAccess(TOKEN, base_backoff=1.0, max_backoff=60.0,
                            global_max_failures=5, global_window=60.0, clock=clock)
    for cid in range(5):  # a fresh client id per try, as a reconnecting attacker gets
        assert access.check(cid, "guess").retry_after == 1.0
    d = access.check(5, "guess")
    assert d.verdict is Verdict.WRONG_TOKEN and d.retry_after == 60.0
    # ... but the cap never refuses a correct token (W1).
    assert access.check(99, TOKEN).granted
    clock.now += 61.0
    assert access.check(6, "guess").retry_after == 1.0


def test_w1_guessers_never_keep_the_operator_out() -> None:
    """Issue 11, W1: 25 viewers cycling wrong tries every 50 ms while the real operator
    (connected, same machine) tries the right token every 3 s for 120 s."""
    clock = FakeClock()
    access = OperatorAccess(TOKEN, clock=clock)
    OPERATOR = 10**9  # noqa: N806 - an id no reconnecting attacker reaches
    access.connect(OPERATOR, "127.0.0.1")  # the operator's page, open before the attack
    clock.now += 1.0
    attackers = list(range(25))
    for cid in attackers:
        access.connect(cid, "127.0.0.1")
    refused = granted = wrong_checked = 0
    next_id = 25
    for tick in range(int(120 / 0.05)):
        clock.now += 0.05
        cid = attackers[tick % 25]
        d = access.check(cid, f"guess-{tick}")
        assert not d.granted
        wrong_checked += d.verdict is Verdict.WRONG_TOKEN
        if d.verdict is Verdict.THROTTLED:  # reconnect: a fresh id from the same source
            access.forget(cid)
            attackers[tick % 25] = next_id
            access.connect(next_id, "127.0.0.1")
            next_id += 1
        if tick % 60 == 0:
            if access.check(OPERATOR, TOKEN).granted:
                granted += 1
            else:
                refused += 1
    assert refused == 0 and granted == 40
    # Reconnecting does not reset the back-off (each window starts at the source's
    # count): each of the 25 connections had its tokens looked at about once per
    # longest window (60 s), not every 50 ms.
    assert wrong_checked <= 25 * (1 + 120 / 60), wrong_checked


def test_a_client_connected_during_its_sources_backoff_waits_it_out() -> None:
    clock = FakeClock()
    access = OperatorAccess(TOKEN, base_backoff=1.0, max_backoff=60.0, clock=clock)
    access.connect(1, "10.0.0.5")
    for _ in range(4):
        access.check(1, "guess")
        clock.now += 100.0
    clock.now -= 100.0
    access.forget(1)
    access.connect(2, "10.0.0.5")  # reconnected: a fresh id, the same source
    d = access.check(2, TOKEN)
    assert d.verdict is Verdict.THROTTLED and d.retry_after == pytest.approx(8.0)
    access.connect(3, "10.0.0.9")  # another machine is not slowed down
    assert access.check(3, TOKEN).granted
    clock.now += 8.0
    assert access.check(2, TOKEN).granted


def test_token_comparison_uses_compare_digest(monkeypatch: pytest.MonkeyPatch) -> None:
    calls: list[tuple[bytes, bytes]] = []
    real = hmac.compare_digest

    def spy(a: bytes, b: bytes) -> bool:
        calls.append((a, b))
        return real(a, b)

    monkeypatch.setattr(hmac, "compare_digest", spy)
    access = OperatorAccess(TOKEN)
    assert access.check(1, f"  {TOKEN}\n").granted  # pasted with whitespace
    assert calls and calls[-1][1] == TOKEN.encode()


@pytest.mark.parametrize("junk", [None, 12345, b"bytes", ["list"], {"a": 1}, float("nan"), ""])
def test_non_string_or_empty_tokens_are_wrong(junk: Any) -> None:
    clock = FakeClock()
    access = OperatorAccess(TOKEN, clock=clock)
    assert access.check(1, junk).verdict is Verdict.WRONG_TOKEN


@settings(max_examples=200, deadline=None)
@given(st.text(max_size=300))
def test_no_other_string_is_ever_granted(guess: str) -> None:
    clock = FakeClock()
    access = OperatorAccess(TOKEN, clock=clock, global_max_failures=10**6)
    assert access.check(1, guess).granted == (guess.strip() == TOKEN)


def test_generated_tokens_and_token_text() -> None:
    tokens = {generate_token() for _ in range(100)}
    assert len(tokens) == 100 and all(len(t) >= 22 for t in tokens)
    for t in tokens:
        assert check_token_text(t) == t
    for bad in ("", "a b", "x" * 300, "tab\there", "nl\n"):
        with pytest.raises(ValueError):
            check_token_text(bad)
    assert "correct" not in repr(OperatorAccess(TOKEN))


@pytest.mark.parametrize(
    "host, loopback",
    [("127.0.0.1", True), ("127.3.2.1", True), ("::1", True), ("[::1]", True),
     ("localhost", True), ("0.0.0.0", False), ("::", False), ("192.168.1.10", False),
     ("no.such.host.invalid", False)],
)
def test_is_loopback_host(host: str, loopback: bool) -> None:
    assert is_loopback_host(host) is loopback


# ------------------------------------------------------------------ served enforcement


def _free_port() -> int:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _page_served(port: int) -> bool:
    """True if the server on ``port`` answers an HTTP GET of its page."""
    import urllib.request

    try:
        with urllib.request.urlopen(f"http://127.0.0.1:{port}/", timeout=5.0) as resp:
            return bool(resp.status == 200)
    except OSError:
        return False


def _start(app: Any) -> threading.Thread:
    th = threading.Thread(target=app.run_forever, daemon=True)
    th.start()
    return th


@pytest.fixture()
def token_app(tmp_path: Path) -> Iterator[Any]:
    from mmteleop_app.teleop import TeleopApp

    # A fake clock that only the tests advance: no back-off window runs out (or is still
    # open) because the machine was slow or quick (issue 26, H11).
    clock = FakeClock()
    access = OperatorAccess(TOKEN, base_backoff=0.3, max_backoff=2.0, clock=clock)
    app = TeleopApp(host="127.0.0.1", port=_free_port(), rate=200.0, access=access)
    app.recordings_dir = tmp_path
    app.test_clock = clock
    th = _start(app)
    try:
        yield app
    finally:
        app.close()
        th.join(timeout=5)





def take_control(client: WsClient, view: Any, token: str) -> None:
    client.gui_update(uuid(view.token_in), token)
    assert wait_until(lambda: view.token_in.value in (token, ""))
    client.click(uuid(view.take_btn))


def test_token_gates_control_and_wrong_tries_are_slowed(
    token_app: Any, caplog: pytest.LogCaptureFixture
) -> None:
    app = token_app
    a, view_a = connect(app)
    b, view_b = connect(app)
    try:
        # With a token nobody is operator on connect; viewers see the token field.
        assert app.seat.free and view_a.token_in.visible
        app.test_clock.now += 1.0  # both pages were open before b's wrong try
        with caplog.at_level(logging.WARNING, logger="mmteleop_app"):
            take_control(b, view_b, "not-the-token")
            assert wait_until(lambda: "wrong operator token" in caplog.text)
        assert app.seat.free
        assert view_b.token_in.value == ""  # the field is cleared after each try
        # Inside the back-off window the right token is refused too.
        take_control(b, view_b, TOKEN)
        assert wait_until(lambda: app.access.total_failures >= 2)
        assert app.seat.free
        # Another client with the right token gets the seat.
        take_control(a, view_a, TOKEN)
        assert wait_until(lambda: app.seat.operator == view_a.id)
        assert wait_until(lambda: not view_a.token_in.visible)
        # b, after its window (0.3 s: its second try was throttled, not counted as
        # wrong), cannot take an occupied seat even with the token.
        app.test_clock.now += 0.31
        notes_b: list[str] = []
        view_b.notify = lambda title, body, color="red": notes_b.append(title)
        take_control(b, view_b, TOKEN)
        assert wait_until(lambda: "Control is taken" in notes_b)  # the server's answer
        assert app.seat.operator == view_a.id
    finally:
        a.close()
        b.close()


def test_w1_served_guessers_never_keep_the_connected_operator_out(tmp_path: Path) -> None:
    """Issue 11, W1 on the real server: guessers past the global cap, then the operator.

    The access check runs on a fake clock that only this test advances (issue 26, H11):
    the back-off windows last as long as the test needs them to, however slowly the
    machine connects the pages, so nothing here depends on a wall-clock window still
    being open.
    """
    from mmteleop_app.teleop import TeleopApp

    clock = FakeClock()
    access = OperatorAccess(TOKEN, base_backoff=1.0, max_backoff=60.0,
                            global_max_failures=3, global_window=3600.0, clock=clock)
    app = TeleopApp(host="127.0.0.1", port=_free_port(), rate=200.0, access=access)
    app.recordings_dir = tmp_path
    th = _start(app)
    clients: list[WsClient] = []
    try:
        op, view_op = connect(app)  # the operator's page, open before the attack
        clients.append(op)
        clock.now += 1.0
        for i in range(6):
            if i:  # past the previous guess's window (<= max_backoff), not forgiven yet
                clock.now += access.max_backoff + 0.01
            guesser, view_g = connect(app)
            clients.append(guesser)
            said: list[str] = []
            view_g.notify = lambda title, body, color="red", said=said: said.append(title)
            take_control(guesser, view_g, f"guess-{i}")
            assert wait_until(lambda said=said: said), i
            assert said == ["Wrong token"], said  # looked at, not throttled
        assert access.total_failures == 6 and app.seat.free  # past the global cap
        # A page opened now, from the guessers' address, waits the source's window out,
        # however long its connect took (the fake clock stood still meanwhile):
        late, view_late = connect(app)
        clients.append(late)
        notes: list[str] = []
        view_late.notify = lambda title, body, color="red": notes.append(title)
        take_control(late, view_late, TOKEN)
        assert wait_until(lambda: notes)
        assert notes == ["Too many wrong tokens"] and app.seat.free
        # ... but the operator, connected before, is let in with the right token at once.
        take_control(op, view_op, TOKEN)
        assert wait_until(lambda: app.seat.operator == view_op.id)
    finally:
        for c in clients:
            c.close()
        app.close()
        th.join(timeout=5)


def _snapshot(app: Any) -> dict[str, Any]:
    status = app.loop.status()
    cmd = status.command
    return {
        "eps": cmd.eps, "p": cmd.p_world_target.copy(), "q": cmd.q_world_target.copy(),
        "v_y": cmd.v_y, "gains": (status.gains.kp, status.gains.ko),
        "source": status.eps_source, "paused": status.paused, "recording": status.recording,
        "scenario": status.scenario_active,
    }


def _assert_same(before: dict[str, Any], after: dict[str, Any]) -> None:
    for key, value in before.items():
        np.testing.assert_array_equal(value, after[key], err_msg=key)


def test_non_operator_inputs_are_ignored_server_side(token_app: Any) -> None:
    app = token_app
    op, view_op = connect(app)
    watcher, view_w = connect(app)
    try:
        take_control(op, view_op, TOKEN)
        assert wait_until(lambda: app.seat.operator == view_op.id)
        before = _snapshot(app)
        far = (before["p"] + [0.5, 0.5, 0.3]).tolist()
        refused: list[str] = []
        view_w.notify = lambda title, body, color="red": refused.append(title)
        # Everything a crafted client could send from the watcher's page.
        watcher.gui_update(uuid(view_w.eps), 0.9)
        watcher.gui_update(uuid(view_w.target), far)
        watcher.gui_update(uuid(view_w.rpy), [10.0, 20.0, 30.0])
        watcher.gui_update(uuid(view_w.robot.kp), 7.0)
        watcher.gui_update(uuid(view_w.robot.ko), 7.0)
        watcher.gui_update(uuid(view_w.robot.v_y), 0.4)
        watcher.gui_update(uuid(view_w.eps_source), "reach")
        for btn in (view_w.robot.pause_btn, view_w.robot.reset_btn, view_w.robot.scenario_btn,
                    view_w.rec_start, view_w.release_btn, view_w.snap_btn):
            watcher.click(uuid(btn))
        watcher.drag("/target_gizmo", str(view_w.id), [((1.0, 0.0, 0.0, 0.0), far)] * 3)
        # The server pushes the watcher's widgets back to the loop's values.
        assert wait_until(lambda: view_w.eps.value == before["eps"], timeout=30.0)
        assert wait_until(lambda: view_w.robot.kp.value == before["gains"][0], timeout=30.0)
        # Each refused input and button (all but "release", which a watcher may press
        # harmlessly) tells the watcher so: the server has handled all twelve.
        assert wait_until(lambda: refused.count("Watching only") >= 12), refused
        # The gizmo's refusals say nothing; its messages came last: a grace period for them
        # (this can only let a wrongly applied drag go unseen, never fail a correct server).
        time.sleep(0.5)
        _assert_same(before, _snapshot(app))
        assert app.seat.operator == view_op.id
        # The operator's inputs do arrive (the same messages, the other client).
        op.gui_update(uuid(view_op.eps), 0.7)
        op.gui_update(uuid(view_op.robot.kp), 3.0)
        assert wait_until(lambda: app.loop.status().command.eps == pytest.approx(0.7))
        assert wait_until(lambda: app.loop.status().gains.kp == pytest.approx(3.0))
    finally:
        op.close()
        watcher.close()


def test_loopback_without_token_keeps_first_come_operator() -> None:
    from mmteleop_app.teleop import TeleopApp

    app = TeleopApp(host="127.0.0.1", port=_free_port(), rate=100.0)
    th = _start(app)
    try:
        assert not app.access.required
        a, view_a = connect(app)
        assert wait_until(lambda: app.seat.operator == view_a.id)
        assert not view_a.token_in.visible
        a.close()
        assert wait_until(lambda: app.seat.free)
    finally:
        app.close()
        th.join(timeout=5)


def test_serve_on_a_network_host_prints_a_warning_and_a_token(tmp_path: Path) -> None:
    """``serve()`` as on a network interface (the loopback check forced to False, so the
    test still only listens on 127.0.0.1)."""
    port = _free_port()
    code = (
        "import mmteleop_app.serving as s; s.is_loopback_host = lambda host: False; "
        f"s.serve(host='127.0.0.1', port={port}, rate=100.0)"
    )
    env = dict(os.environ, PYTHONPATH=str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    proc = subprocess.Popen([sys.executable, "-c", code], cwd=tmp_path, env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        assert proc.stdout is not None
        lines = []
        for line in proc.stdout:  # viser's banner, then ours
            lines.append(line)
            if "open http://127.0.0.1" in line:
                break
        # The banner is printed just before the main thread enters its serving loop; wait
        # until the page is really served before going on.
        assert wait_until(lambda: _page_served(port), timeout=60.0), lines
        mine = [x for x in lines if x.startswith("mmteleop: operator token: ")]
        assert len(mine) == 1, lines
        token = mine[0].split(":")[-1].strip()
        assert len(token) >= 22
        assert check_token_text(token) == token
    finally:
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=30)
    assert "warning: listening on 127.0.0.1, reachable from the network" in err
    assert proc.returncode == 0
