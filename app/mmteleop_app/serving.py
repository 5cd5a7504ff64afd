"""``mmteleop serve``: the page served at once, the loop and the app when the kernel is
ready (:mod:`.starting`), the live Foxglove stream and a Python master device beside
them, until Ctrl-C or SIGTERM."""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Any

from mmteleop.runtime import InputMap, MasterInput, generate_token, is_loopback_host
from mmteleop.runtime.demonstrations import CollectOptions

from .devices import start_master
from .page import start_server, tls_context
from .signals import serve_until_stopped
from .starting import READY, go_live
from .teleop import TeleopApp

__all__ = ["serve"]


def _warn_network(host: str, tls: bool) -> None:
    plain = ("the connection is plain HTTP, not encrypted: use a trusted network or a "
             "tunnel, or --tls-cert" if not tls else "served over TLS")
    print(f"mmteleop: warning: listening on {host}, reachable from the network; anybody "
          f"can watch, taking control needs the operator token ({plain})",
          file=sys.stderr, flush=True)


def serve(
    host: str = "127.0.0.1",
    port: int = 8080,
    rate: float = 200.0,
    record: Path | None = None,
    token: str | None = None,
    realtime: bool = True,
    robot: str | None = None,
    foxglove_port: int | None = None,
    loop_process: bool = True,
    foxglove_host: str = "127.0.0.1",
    keep_cpus_awake: bool = False,
    collect: CollectOptions | None = None,
    input_map: InputMap | None = None,
    master: MasterInput | None = None,
    tls: tuple[Path, Path] | None = None,
) -> None:
    """Serve the live teleoperation page; blocks until Ctrl-C (or SIGTERM).

    On a loopback ``host`` anybody who opens the page may take control (unless a
    ``token`` is given); elsewhere it needs ``token``, or one generated and printed.

    Args:
        host, port: Interface and TCP port to listen on.
        rate: Control rate [Hz] (up to 1 kHz and beyond on a quiet machine).
        record: Record the session to this MCAP file from the start.
        token: Operator token (see above).
        realtime: Real-time scheduling of the control thread where permitted.
        robot: A shipped robot or a description (docs/robots.md); None: the embedded one.
        foxglove_port: Also stream the loop to the Foxglove app on this port of
            ``foxglove_host`` (:class:`~mmteleop.runtime.foxglove_live.FoxgloveLive`;
            no token: the CLI binds it off loopback only with ``--foxglove-public``).
        loop_process: The loop and its recorder in a process of their own (RemoteLoop).
        keep_cpus_awake: Keep CPUs out of deep idle states (``--realtime``; costs power).
        collect: Collect demonstrations (see :class:`TeleopApp`).
        input_map, master: ``--input-map`` and ``--master`` (:mod:`mmteleop_app.devices`).
        tls: ``(cert, key)`` PEM files: https (``--tls-cert/--tls-key``, docs/devices.md).
    """
    context = None if tls is None else tls_context(*tls)  # bad files: one line, no port
    if generated := token is None and not is_loopback_host(host):
        token = generate_token()
    if not is_loopback_host(host):
        _warn_network(host, context is not None)
    shown = "127.0.0.1" if host in ("0.0.0.0", "::", "") else host

    lives: list[Any] = []

    def make_app() -> TeleopApp:
        server = start_server(host, port, "mmteleop", tls=context)  # the loop comes later
        app = go_live(server, shown, [f"operator token: {token}"] if generated else [],
                      lambda: TeleopApp(host=host, port=port, rate=rate, record=record,
                                        token=token, realtime=realtime, robot=robot,
                                        loop_process=loop_process, server=server,
                                        keep_cpus_awake=keep_cpus_awake,
                                        collect=collect, input_map=input_map),
                      scheme="http" if context is None else "https")
        if master is not None:
            lives.append(start_master(app, master))
        if foxglove_port is not None:
            from mmteleop.runtime.foxglove_live import FoxgloveLive

            try:
                lives.append(FoxgloveLive(app.loop, port=foxglove_port,
                                          host=foxglove_host).start())
            except BaseException:
                app.close()
                raise
        return app

    def banner(app: Any) -> list[str]:
        fox = "127.0.0.1" if foxglove_host in ("0.0.0.0", "::", "") else foxglove_host
        extra = [f"Foxglove: open ws://{fox}:{live.port} in the Foxglove app"
                 for live in lives if hasattr(live, "port")]
        return [READY, *extra]

    try:
        serve_until_stopped(make_app, banner, "mmteleop")
    finally:
        for live in lives:
            live.stop()
