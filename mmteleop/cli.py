"""The ``mmteleop`` command line: scenario, compare, export, urdf, serve, replay, bench."""

from __future__ import annotations

import argparse
import contextlib
import math
import os
import socket
import sys
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import NoReturn

from mmteleop._version import __version__
from mmteleop.exceptions import MmteleopError, UsageError, one_line

TOKEN_ENV = "MMTELEOP_TOKEN"
"""Environment variable that may hold the operator token (kept out of the process list)."""



class _Parser(argparse.ArgumentParser):
    """An ArgumentParser whose errors are one line (plus a hint), exit status 2."""

    def error(self, message: str) -> NoReturn:
        self.exit(2, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


def _positive_float(lo: float, hi: float, what: str):  # noqa: ANN202
    def parse(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{what} must be a number, got {text!r}") from None
        if not math.isfinite(value) or not lo <= value <= hi:
            raise argparse.ArgumentTypeError(f"{what} must be in [{lo:g}, {hi:g}], got {text!r}")
        return value

    return parse


def _port(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"port must be an integer, got {text!r}") from None
    if not 1 <= value <= 65535:
        raise argparse.ArgumentTypeError(f"port must be in [1, 65535], got {text!r}")
    return value


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of ``mmteleop``."""
    from mmteleop.sim.scenario import SCENARIOS

    parser = _Parser(
        prog="mmteleop",
        description="Weighted motion and shape control of a redundant mobile manipulator: "
        "a browser teleoperation demo and headless tools.",
    )
    parser.add_argument("--version", action="version", version=f"mmteleop {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)

    p = sub.add_parser("serve", help="serve the teleoperation page (the demo)",
                       description="Run the control loop and serve the Viser page.")
    p.add_argument("--host", default="127.0.0.1",
                   help="interface to bind (default 127.0.0.1; any other address, e.g. "
                   "0.0.0.0, exposes it to the network and needs an operator token)")
    p.add_argument("--port", type=_port, default=8080, help="TCP port (default 8080)")
    p.add_argument("--rate", type=_positive_float(1.0, 2000.0, "--rate"), default=200.0,
                   help="control rate in Hz (default 200, up to 2000)")
    p.add_argument("--record", type=Path, metavar="FILE.mcap",
                   help="record the session from the start to this MCAP file")
    token = p.add_mutually_exclusive_group()
    token.add_argument("--token-file", type=Path, metavar="FILE",
                       help="read the operator token needed to take control from the first "
                       f"line of FILE (or set {TOKEN_ENV}; default: none on a loopback host, "
                       "generated and printed at start on any other host)")
    token.add_argument("--token", metavar="TOKEN",
                       help="the operator token itself; other users of this machine can read "
                       "it in the process list, so prefer --token-file or "
                       f"{TOKEN_ENV}")
    p.add_argument("--no-realtime", dest="realtime", action="store_false",
                   help="turn off real-time scheduling: no SCHED_FIFO priority for the "
                   "control thread and no request keeping idle CPUs awake (both are on by "
                   "default where the system permits them, for steady 1-kHz steps)")

    p = sub.add_parser("scenario", help="run a scripted scenario headless and record it",
                       description="Run a scenario headless (e.g. the paper's Section 3).")
    p.add_argument("name", choices=sorted(SCENARIOS), help="scenario name")
    p.add_argument("--out", type=Path, required=True, metavar="RUN.mcap",
                   help="MCAP file to write")
    p.add_argument("--dt", type=_positive_float(1e-5, 0.1, "--dt"), default=0.001,
                   help="control period in seconds (default 0.001, i.e. 1 kHz)")
    p.add_argument("--plots", type=Path, metavar="DIR", help="also write the figures to DIR")

    _add_compare_parser(sub, sorted(SCENARIOS))

    p = sub.add_parser("export", help="export a recording to CSV and/or PNG figures",
                       description="Export a recording (MCAP) to CSV and/or figures.")
    p.add_argument("recording", type=Path, metavar="REC.mcap")
    p.add_argument("--csv", type=Path, metavar="OUT.csv", help="write one row per control step")
    p.add_argument("--plots", type=Path, metavar="DIR", help="write PNG figures (Figs. 4-7)")

    p = sub.add_parser("replay", help="replay a recording in the browser",
                       description="Serve a recording with a timeline; no controller runs.")
    p.add_argument("recording", type=Path, metavar="FILE.mcap")
    p.add_argument("--host", default="127.0.0.1", help="interface to bind (default 127.0.0.1)")
    p.add_argument("--port", type=_port, default=8080, help="TCP port (default 8080)")
    p.add_argument("--ghost", type=Path, action="append", default=[], metavar="OTHER.mcap",
                   help="also draw this recording as a ghost robot on the same timeline "
                   "(up to twice; e.g. another controller of a `mmteleop compare` run)")

    p = sub.add_parser("urdf", help="regenerate the URDF from the robot parameters",
                       description="Write the URDF generated from a robot parameter file.")
    p.add_argument("--params", type=Path, help="robot TOML (default: the embedded robot)")
    p.add_argument("--out", type=Path, help="URDF to write (default: the embedded URDF)")
    p.add_argument("--check", action="store_true",
                   help="only check that the URDF is up to date (exit 1 if not)")

    p = sub.add_parser("bench", help="measure controller, loop and served-loop speed",
                       description="Benchmark the controller, the loop, the scenario and the "
                       "served app; every figure beside its ratio to Pinocchio's own calls.")
    p.add_argument("--json", action="store_true", help="print the report as JSON")
    p.add_argument("--quick", action="store_true",
                   help="tiny repetition counts and short phases (smoke test; noisy figures)")
    p.add_argument("--no-served", dest="served", action="store_false",
                   help="skip the served-loop measurement (viser + websocket viewers)")
    p.add_argument("--plot", type=Path, metavar="FILE.png",
                   help="also sweep the served loop over control rates and plot it")
    return parser


def _add_compare_parser(sub: argparse._SubParsersAction, scenarios: list[str]) -> None:
    """``mmteleop compare SCENARIO --controllers A,B --out DIR``."""
    from mmteleop.control.controllers import CONTROLLERS

    p = sub.add_parser(
        "compare", help="run several controllers on one scenario and compare them",
        description="Run each controller on the same scenario, record each to DIR/NAME.mcap "
        "and write a per-eps-segment table (compare.md, compare.csv) and an overlay figure "
        "(compare.png). Controllers: " + "; ".join(
            f"{name}: {plugin.description}" for name, plugin in CONTROLLERS.items()))
    p.add_argument("name", choices=scenarios, help="scenario name")
    p.add_argument("--controllers", default="weighted,literal,exact-pinv,unweighted",
                   metavar="A,B,...",
                   help="comma-separated controller names (default: weighted,literal,"
                   f"exact-pinv,unweighted; known: {', '.join(CONTROLLERS)})")
    p.add_argument("--out", type=Path, required=True, metavar="DIR",
                   help="folder for the recordings, the table and the figure (created)")
    p.add_argument("--dt", type=_positive_float(1e-5, 0.1, "--dt"), default=0.001,
                   help="control period in seconds (default 0.001, i.e. 1 kHz)")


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

    from mmteleop.io import Recorder, read_recording
    from mmteleop.sim.scenario import SCENARIOS, run_scenario, scenario_settings
    from mmteleop.sim.simulation import Simulation

    scenario = SCENARIOS[args.name]()
    sim = Simulation()
    with scenario_settings(sim, scenario):  # record the settings the run really uses
        meta = sim.metadata()
    meta["scenario"] = {"name": scenario.name, "description": scenario.description,
                        "dt": args.dt, "duration": scenario.duration}
    n_steps = scenario.n_steps(args.dt)
    if args.plots is not None and args.plots.exists() and not args.plots.is_dir():
        raise UsageError(f"--plots {args.plots} is a file, not a folder")
    with Recorder(args.out, meta) as rec:  # a bad --out fails here, before any output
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


def _cmd_compare(args: argparse.Namespace) -> int:
    from mmteleop.compare import run_compare, write_csv, write_figure, write_markdown
    from mmteleop.control.controllers import make_controller, parse_controller_names
    from mmteleop.model import MobileManipulator
    from mmteleop.sim.scenario import SCENARIOS

    names = parse_controller_names(args.controllers)
    scenario = SCENARIOS[args.name]()
    out: Path = args.out
    if out.exists() and not out.is_dir():
        raise UsageError(f"--out {out} is a file, not a folder")
    model = MobileManipulator()
    for name in names:  # a missing extra fails here, before any output
        make_controller(name, model)
    created = not out.exists()
    out.mkdir(parents=True, exist_ok=True)
    written = [out / f"{n}.mcap" for n in names] + [
        out / f"compare.{ext}" for ext in ("md", "csv", "png")]
    print(f"compare {scenario.name}: {', '.join(names)} ({scenario.n_steps(args.dt)} steps "
          f"of {args.dt:g} s each) -> {out}", flush=True)
    try:
        runs = run_compare(scenario, names, out, args.dt,
                           say=lambda line: print(line, flush=True))
        rows = [row for run in runs for row in run.rows]
        title = f"Controllers compared on the {scenario.name} scenario (dt = {args.dt:g} s)"
        paths = [write_markdown(rows, out / "compare.md", title),
                 write_csv(rows, out / "compare.csv"),
                 write_figure(runs, out / "compare.png",
                              [seg.t_start for seg in scenario.segments[1:]])]
    except BaseException:
        for path in written:
            path.unlink(missing_ok=True)
        if created:
            with contextlib.suppress(OSError):
                out.rmdir()
        raise
    print(f"  wrote {', '.join(str(p) for p in paths)}")
    return 0


def _cmd_export(args: argparse.Namespace) -> int:
    from mmteleop.io import read_recording

    if args.csv is None and args.plots is None:
        raise UsageError("nothing to do: give --csv OUT.csv and/or --plots DIR")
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
    return 0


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
    _check_port_free(args.host, args.port)
    from mmteleop_app.teleop import serve

    serve(host=args.host, port=args.port, rate=args.rate, record=args.record, token=token,
          realtime=args.realtime)
    return 0


def _cmd_bench(args: argparse.Namespace) -> int:
    from mmteleop.bench import main as bench_main

    return bench_main(json_out=args.json, quick=args.quick, plot=args.plot, served=args.served)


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
    from mmteleop_app.replay import replay

    replay(args.recording, host=args.host, port=args.port, ghosts=args.ghost)
    return 0


_COMMANDS = {
    "scenario": _cmd_scenario,
    "compare": _cmd_compare,
    "export": _cmd_export,
    "urdf": _cmd_urdf,
    "serve": _cmd_serve,
    "replay": _cmd_replay,
    "bench": _cmd_bench,
}


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``mmteleop``; returns the exit status."""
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
