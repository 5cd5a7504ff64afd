"""mmteleop_app.signals: a stop at any moment after the app exists closes it."""

from __future__ import annotations

import pytest

from mmteleop_app.signals import serve_until_stopped


class _App:
    port = 0

    def __init__(self) -> None:
        self.closed = 0
        self.served = False

    def run_forever(self) -> None:
        self.served = True
        raise KeyboardInterrupt  # Ctrl-C while serving

    def close(self) -> None:
        self.closed += 1


def test_a_stop_while_serving_closes_the_app(capsys: pytest.CaptureFixture[str]) -> None:
    app = _App()
    serve_until_stopped(lambda: app, lambda a: ["serving"], "prog")
    assert app.served and app.closed == 1
    assert capsys.readouterr().out.splitlines() == ["prog: serving", "prog: stopped"]


def test_a_stop_while_the_banner_prints_still_closes_the_app() -> None:
    app = _App()

    def banner(a: object) -> list[str]:
        raise KeyboardInterrupt  # the signal lands between start-up and serving

    serve_until_stopped(lambda: app, banner, "prog")
    assert app.closed == 1 and not app.served
