"""The ``mmteleop`` command line: scenario, compare, export, urdf, serve, replay, bench,
collect, dataset."""

from __future__ import annotations

import argparse
import os
import socket
import sys
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING

from mmteleop.exceptions import MmteleopError, UsageError, one_line
from mmteleop.lifetime import follow_parent_from_env

if TYPE_CHECKING:
    from mmteleop.io import Recording

from mmteleop.cli_args import TOKEN_ENV, build_parser

CLIP_FPS, MAX_CLIP_FPS, LEROBOT_FPS = 30.0, 120.0, 50.0
"""``--fps`` of ``export``: its default for --html/--video, their most, and for --lerobot."""

__all__ = ["TOKEN_ENV", "build_parser", "main", "make_simulation", "operator_token"]


def make_simulation(robot: str | None):  # noqa: ANN201
    """The simulation of ``--robot`` (a shipped name or a description file).

    Raises:
        MmteleopError: the robot cannot be loaded (one line).
    """
    from mmteleop.sim.simulation import Simulation

    return Simulation.for_robot(robot)


def _check_port_free(host: str, port: int) -> None:
    """Fail with one line unless the server could listen on ``host:port``.

    The probe binds with ``SO_REUSEADDR``, as the server's own listening socket does
    (asyncio's default on POSIX), so that connections of a server just stopped, still in
    TIME_WAIT, do not make the port look taken.
    """
    try:
        infos = socket.getaddrinfo(host, port, type=socket.SOCK_STREAM)
    except socket.gaierror as exc:
        raise UsageError(f"cannot resolve host {host!r}: {exc.strerror}") from None
    family, kind, proto, _, addr = infos[0]
    with socket.socket(family, kind, proto) as s:
        if os.name == "posix":
            s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            s.bind(addr)
        except OSError as exc:
            raise UsageError(f"cannot listen on {host}:{port}: {exc.strerror}") from None


def _cmd_scenario(args: argparse.Namespace) -> int:
    import numpy as np

    from mmteleop.io import open_recorder, read_recording
    from mmteleop.io.foxglove import FoxgloveChannels, foxglove_robot
    from mmteleop.model import RobotModel
    from mmteleop.robot.shipped import robot_description
    from mmteleop.sim.scenario import (
        check_scenario,
        run_scenario,
        scenario_for,
        scenario_settings,
    )
    from mmteleop.sim.simulation import Simulation

    if args.name == "demo":
        from mmteleop.collect.command import demo_scenario

        return demo_scenario(args)
    model = RobotModel(robot_description(args.robot))  # quick: no kernel yet
    check_scenario(args.name, model.description.name)  # a wrong name is told at once
    sim = Simulation(model)
    scenario = scenario_for(args.name, sim)
    with scenario_settings(sim, scenario):  # record the settings the run really uses
        meta = sim.metadata()
    meta["scenario"] = {"name": scenario.name, "description": scenario.description,
                        "dt": args.dt, "duration": scenario.duration}
    n_steps = scenario.n_steps(args.dt)
    if args.plots is not None and args.plots.exists() and not args.plots.is_dir():
        raise UsageError(f"--plots {args.plots} is a file, not a folder")
    channels = [FoxgloveChannels(robot=foxglove_robot(sim))]  # /tf, /scene, ... of any robot
    # a bad --out fails here, before any output
    with open_recorder(args.out, meta, dt=args.dt, channels=channels) as rec:
        print(f"scenario {scenario.name}: {scenario.description}")
        print(f"  {n_steps} steps of {args.dt:g} s -> {args.out}")
        start = time.perf_counter()
        next_report = [5.0]

        def on_step(state) -> None:  # noqa: ANN001
            rec.write(state)
            if state.t + args.dt >= next_report[0] - 1e-9:  # the step before a boundary
                next_report[0] += 5.0
                print(f"  t = {state.t:5.1f} s  |e_p| = {np.linalg.norm(state.e_p):.4f} m  "
                      f"|e_v| = {np.linalg.norm(state.e_o):.4f}  eps = {state.eps:.2f}",
                      flush=True)

        states = run_scenario(scenario, dt=args.dt, sim=sim, on_step=on_step)
    if rec.error:
        raise UsageError(f"recording failed: {rec.error}")
    wall = time.perf_counter() - start
    print(f"  done: {scenario.duration:g} s simulated in {wall:.2f} s wall "
          f"({scenario.duration / wall:.1f}x real time); {len(states)} steps recorded, "
          f"{args.out.stat().st_size / 1e6:.2f} MB")
    if args.plots is not None:
        from mmteleop.io.export import export_plots

        paths = export_plots(read_recording(args.out), args.plots)
        print(f"  figures: {', '.join(str(p) for p in paths)}")
    return 0


def _export_lerobot(args: argparse.Namespace) -> None:
    from mmteleop.io.lerobot import export_lerobot

    fps = LEROBOT_FPS if args.fps is None else args.fps
    episodes = export_lerobot(args.recording, args.lerobot, fps=fps)
    frames = sum(e.length for e in episodes)
    print(f"wrote {args.lerobot} (LeRobot v3.0: {len(episodes)} episodes, {frames} frames "
          f"at {fps:g} fps)")


def _cmd_export(args: argparse.Namespace) -> int:
    from mmteleop.io import read_recording

    if all(getattr(args, k) is None for k in ("csv", "plots", "html", "video", "lerobot")):
        raise UsageError("nothing to do: give --csv OUT.csv, --plots DIR, --html OUT.html, "
                         "--video OUT.mp4 and/or --lerobot DIR")
    if args.recording.is_dir() and any(getattr(args, k) is not None
                                       for k in ("csv", "plots", "html", "video")):
        raise UsageError(f"{args.recording} is a folder: only --lerobot takes a folder")
    _check_clip(args)
    if args.lerobot is not None:
        _export_lerobot(args)
        if all(getattr(args, k) is None for k in ("csv", "plots", "html", "video")):
            return 0
    recording = read_recording(args.recording)
    for warning in recording.warnings:
        print(f"warning: {warning}", file=sys.stderr)
    if args.csv is not None:
        from mmteleop.io.export import export_csv

        path = export_csv(recording, args.csv)
        print(f"wrote {path} ({len(recording.states)} rows)")
    if args.plots is not None:
        from mmteleop.io.export import export_plots

        for path in export_plots(recording, args.plots):
            print(f"wrote {path}")
    if args.html is not None:
        _export_html(args, recording)
    if args.video is not None:
        _export_video(args, recording)
    return 0


def _check_clip(args: argparse.Namespace) -> None:
    """Fail before reading the recording on a clip that cannot be (``--start >= --end``)."""
    if args.start is not None and args.end is not None and args.start >= args.end:
        raise UsageError(f"--start {args.start:g} s is not before --end {args.end:g} s")
    if (args.fps is not None and args.fps > MAX_CLIP_FPS
            and (args.html is not None or args.video is not None)):
        raise UsageError(f"--fps {args.fps:g}: --html and --video take at most "
                         f"{MAX_CLIP_FPS:g} frames per second")


def _progress(label: str):  # noqa: ANN202
    """A progress bar on stderr (when it is a terminal) for ``(done, total)`` calls."""
    tty = sys.stderr.isatty()
    shown = [-1]

    def report(done: int, total: int) -> None:
        percent = 100 * done // max(total, 1)
        if not tty or percent == shown[0]:
            return
        shown[0] = percent
        bar = "#" * (percent * 30 // 100)
        end = "\n" if done >= total else ""
        print(f"\r{label} [{bar:<30}] {percent:3d} % ({done}/{total} frames)", end=end,
              file=sys.stderr, flush=True)

    return report


def _export_html(args: argparse.Namespace, recording: Recording) -> None:
    from mmteleop_app.entries import export_html

    start = time.perf_counter()
    fps = CLIP_FPS if args.fps is None else args.fps
    out = export_html(recording, args.html, fps=fps, start=args.start,
                      end=args.end, title=args.title, progress=_progress("html"))
    capped = f" (capped from {fps:g})" if out.fps < fps - 1e-9 else ""
    print(f"wrote {out.path} ({out.n_bytes / 1e6:.2f} MB, {out.n_frames} frames at "
          f"{out.fps:.3g} fps{capped}, {out.duration:.1f} s, "
          f"{time.perf_counter() - start:.1f} s)")


def _export_video(args: argparse.Namespace, recording: Recording) -> None:
    from mmteleop.io.video import export_video

    start = time.perf_counter()
    out = export_video(recording, args.video, fps=CLIP_FPS if args.fps is None else args.fps,
                       start=args.start,
                       end=args.end, progress=_progress("video"))
    print(f"wrote {out.path} ({out.n_bytes / 1e6:.2f} MB, {out.n_frames} frames of "
          f"{out.width}x{out.height} at {out.fps:g} fps, {out.duration:.1f} s, "
          f"{time.perf_counter() - start:.1f} s)")


def _cmd_urdf(args: argparse.Namespace) -> int:
    from mmteleop.robot.params import DEFAULT_URDF_PATH, RobotParams, default_params
    from mmteleop.robot.urdf import generate_urdf

    if args.params is not None and args.out is None and not args.check:
        raise UsageError("--params needs --out: the embedded URDF belongs to the embedded robot")
    params = RobotParams.from_toml(args.params) if args.params else default_params()
    out: Path = args.out or DEFAULT_URDF_PATH
    text = generate_urdf(params)
    if args.check:
        try:
            current = out.read_text(encoding="utf-8")
        except OSError as exc:
            raise UsageError(f"cannot read {out}: {exc.strerror}") from None
        if current != text:
            raise UsageError(f"{out} is out of date: run `mmteleop urdf`")
        print(f"{out} is up to date")
        return 0
    try:
        out.write_text(text, encoding="utf-8")
    except OSError as exc:
        raise UsageError(f"cannot write {out}: {exc.strerror}") from None
    print(f"wrote {out}")
    return 0


def operator_token(args: argparse.Namespace, environ: Mapping[str, str]) -> str | None:
    """The operator token from ``--token-file``, ``--token`` or :data:`TOKEN_ENV`, checked.

    Raises:
        UsageError: the file cannot be read, or the token is empty or malformed.
    """
    from mmteleop.runtime import check_token_text

    if args.token_file is not None:
        where = f"--token-file {args.token_file}"
        try:
            lines = args.token_file.read_text(encoding="utf-8").splitlines()
        except (OSError, UnicodeDecodeError) as exc:
            raise UsageError(f"{where}: cannot read it: {one_line(exc)}") from None
        token: str | None = lines[0].strip() if lines else ""
    elif args.token is not None:
        where, token = "--token", args.token
    else:
        where, token = TOKEN_ENV, environ.get(TOKEN_ENV)
    if token is None:
        return None
    try:
        check_token_text(token)
    except ValueError as exc:
        raise UsageError(f"{where}: {exc}") from None
    if where == "--token":
        print(f"mmteleop serve: warning: a token given with --token shows in the process "
              f"list; prefer --token-file or {TOKEN_ENV}", file=sys.stderr)
    return token


def _cmd_serve(args: argparse.Namespace) -> int:
    token = operator_token(args, os.environ)
    if args.record is not None and not args.record.parent.resolve().is_dir():
        raise UsageError(f"cannot record to {args.record}: folder does not exist")
    if args.record is not None and args.record.is_dir():
        raise UsageError(f"cannot record to {args.record}: it is a folder, give a file name")
    if args.robot not in (None, "embedded"):  # a bad description fails before the port
        from mmteleop.robot.shipped import robot_description

        robot_description(args.robot)
    collect = None
    if args.collect is not None:
        from mmteleop.runtime.demonstrations import CollectOptions

        collect = CollectOptions(args.collect, args.task, args.time_limit)
        if args.collect.exists() and not args.collect.is_dir():
            raise UsageError(f"--collect {args.collect} is a file, not a folder")
        if not args.task.strip():
            raise UsageError("--task is empty")
    foxglove_host = _foxglove_host(args)
    from mmteleop.runtime import InputMap, load_input_map, load_master

    input_map = InputMap() if args.input_map is None else load_input_map(args.input_map)
    master = None if args.master is None else load_master(args.master)
    if (args.tls_cert is None) != (args.tls_key is None):
        raise UsageError("--tls-cert and --tls-key go together (a certificate and its key)")
    tls = None if args.tls_cert is None else (args.tls_cert, args.tls_key)
    if tls is not None:
        from mmteleop_app.entries import tls_context

        tls_context(*tls)  # bad files: one line, before the port is taken
    _check_port_free(args.host, args.port)
    if args.foxglove_port is not None:
        if args.foxglove_port == args.port:
            raise UsageError(f"--foxglove-port {args.foxglove_port} is the page's --port")
        _check_foxglove(args.foxglove_port, foxglove_host)
    from mmteleop_app.entries import serve

    serve(host=args.host, port=args.port, rate=args.rate, record=args.record, token=token,
          realtime=args.realtime, robot=args.robot, foxglove_port=args.foxglove_port,
          loop_process=args.loop_process, foxglove_host=foxglove_host,
          keep_cpus_awake=args.keep_cpus_awake, collect=collect, input_map=input_map,
          master=master, tls=tls)
    return 0


def _foxglove_host(args: argparse.Namespace) -> str:
    """Where the live Foxglove stream binds (issue 26, H9): 127.0.0.1, or ``--host``
    with ``--foxglove-public``. foxglove-sdk's WebSocket server has no authentication
    hook, so off loopback the stream would be open to anybody: refused unless asked for.

    Raises:
        UsageError: ``--foxglove-port`` with a ``--host`` off loopback, without the flag.
    """
    from mmteleop.runtime import is_loopback_host

    if args.foxglove_port is None or not args.foxglove_public:
        if args.foxglove_port is not None and not is_loopback_host(args.host):
            raise UsageError(f"--foxglove-port with --host {args.host}: the Foxglove stream "
                             f"needs no token (its server has no authentication), so it "
                             f"stays off the network unless you pass --foxglove-public")
        return "127.0.0.1"
    return str(args.host)


def _check_foxglove(port: int, host: str = "127.0.0.1") -> None:
    """Fail with one line before anything starts if live Foxglove cannot run."""
    import importlib.util

    from mmteleop.runtime.foxglove_live import EXTRA

    if importlib.util.find_spec("foxglove") is None:
        raise UsageError(EXTRA)
    _check_port_free(host, port)


def _cmd_bench(args: argparse.Namespace) -> int:
    if args.robot is not None or args.scaling is not None:
        return _bench_robot(args)
    from mmteleop.bench import main as bench_main

    phases = None
    if args.served or args.plot is not None:
        from mmteleop_app.entries import served_phases

        phases = served_phases()

    return bench_main(json_out=args.json, quick=args.quick, plot=args.plot, served=args.served,
                      phases=phases)


def _bench_robot(args: argparse.Namespace) -> int:
    """``bench --robot`` / ``--scaling``: the rows of :mod:`mmteleop.bench.robots`."""
    import json

    from mmteleop.bench import robots

    counts = dict(reps=60, rounds=2, warmup=20) if args.quick else {}
    report = robots.robot_rows(args.robot or "embedded", **counts)
    if args.scaling is not None:
        ns = (6, 18, 30) if args.quick else (6, 10, 14, 18, 22, 26, 30)
        report["scaling"] = robots.scaling_rows(ns, **counts)
        robots.plot_scaling(report["scaling"], args.scaling)
    print(json.dumps(report, indent=1) if args.json else robots.format_robot_rows(report))
    return 0


def _cmd_replay(args: argparse.Namespace) -> int:
    from mmteleop.io import read_recording

    recording = read_recording(args.recording)  # fail early with a clear line
    for warning in recording.warnings:
        print(f"warning: {warning}", file=sys.stderr)
    if not recording.states:
        raise UsageError(f"nothing to replay: {args.recording} has no steps")
    if len(args.ghost) > 2:
        raise UsageError("at most two --ghost recordings")
    for ghost in args.ghost:
        if not read_recording(ghost).states:
            raise UsageError(f"nothing to replay: {ghost} has no steps")
    _check_port_free(args.host, args.port)
    from mmteleop_app.entries import replay

    replay(args.recording, host=args.host, port=args.port, ghosts=args.ghost)
    return 0


def _compare_command(args: argparse.Namespace) -> int:
    from mmteleop.compare.command import compare_command

    return compare_command(args)


def _collect_command(args: argparse.Namespace) -> int:
    from mmteleop.collect.command import collect_command

    return collect_command(args)


def _dataset_command(args: argparse.Namespace) -> int:
    from mmteleop.collect.command import dataset_command

    return dataset_command(args)


_COMMANDS = {
    "collect": _collect_command,
    "dataset": _dataset_command,
    "scenario": _cmd_scenario,
    "compare": _compare_command,
    "export": _cmd_export,
    "urdf": _cmd_urdf,
    "serve": _cmd_serve,
    "replay": _cmd_replay,
    "bench": _cmd_bench,
}


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``mmteleop``; returns the exit status."""
    follow_parent_from_env()  # a page's export child ends with the page (issue 26, H3)
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.command is None:
        parser.print_help()
        return 2
    import logging

    if args.command in ("serve", "replay"):  # the loop's statistics, faults, wrong tokens
        logging.basicConfig(level=logging.INFO, format="%(asctime)s %(levelname)s %(name)s: "
                            "%(message)s", datefmt="%H:%M:%S")
        logging.getLogger("websockets").setLevel(logging.WARNING)  # one line per connection
    else:  # warnings, and the notice of a first-run kernel compile (else a long silence)
        logging.basicConfig(level=logging.WARNING, format="mmteleop: %(message)s")
        logging.getLogger("mmteleop.control._kernel").setLevel(logging.INFO)
    try:
        return _COMMANDS[args.command](args)
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130
    except MmteleopError as exc:
        print(f"mmteleop {args.command}: error: {exc}", file=sys.stderr)
        return 1
    except OSError as exc:
        where = f" {exc.filename}" if getattr(exc, "filename", None) else ""
        print(f"mmteleop {args.command}: error:{where} {exc.strerror or exc}", file=sys.stderr)
        return 1


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
