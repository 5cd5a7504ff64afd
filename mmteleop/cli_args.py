"""The ``mmteleop`` command line's arguments: one parser function per command.

:mod:`mmteleop.cli` runs the commands; this module only declares what each accepts
(types that fail with one line, ranges, defaults and help).
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path
from typing import Any, NoReturn

from mmteleop._version import __version__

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


def _robot_argument(p: argparse.ArgumentParser) -> None:
    p.add_argument("--robot", metavar="NAME|FILE.toml", default=None,
                   help="the robot: embedded (default), tiago, pr2 (pip install -e "
                   '".[robots]"), or a robot description (docs/robots.md)')


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of ``mmteleop``."""
    parser = _Parser(
        prog="mmteleop",
        description="Weighted motion and shape control of a redundant mobile manipulator: "
        "a browser teleoperation demo and headless tools.",
    )
    parser.add_argument("--version", action="version", version=f"mmteleop {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    for add in (_add_serve, _add_scenario, _add_export, _add_replay, _add_urdf, _add_bench,
                _add_collect, _add_dataset):
        add(sub)
    from mmteleop.sim.scenario import SCENARIOS

    _add_compare_parser(sub, sorted([*SCENARIOS, "reach"]))
    return parser


Subparsers = Any
"""``argparse``'s subparsers action (its class is private)."""


def _add_serve(sub: Subparsers) -> None:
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
    rt = p.add_mutually_exclusive_group()
    rt.add_argument("--realtime", dest="keep_cpus_awake", action="store_true",
                    help="also keep every CPU out of deep idle states while the loop runs "
                    "(writes 0 us to /dev/cpu_dma_latency; needs root): steadier steps at "
                    "high rates, at the cost of power (a laptop's battery); off by default")
    rt.add_argument("--no-realtime", dest="realtime", action="store_false",
                    help="no SCHED_FIFO priority for the control thread (by default it "
                    "gets one where the system permits it: harmless, it only orders this "
                    "machine's threads, and ends with the loop)")
    p.add_argument("--loop-thread", dest="loop_process", action="store_false",
                   help="run the control loop and the recorder on a thread of the page's "
                   "process, sharing its GIL with viser (default: a process of their own, "
                   "which no viewer can delay; docs/performance.md)")
    p.add_argument("--input-map", type=Path, metavar="FILE.toml",
                   help="the gamepad's, SpaceMouse's and keyboard's mapping and speeds "
                   "(docs/devices.md; default: the mapping the page's Device help shows)")
    p.add_argument("--master", type=Path, metavar="SCRIPT.py",
                   help="also drive the target with a Python device: SCRIPT.py defines "
                   "make_master() returning an mmteleop.MasterInput (examples/)")
    p.add_argument("--tls-cert", type=Path, metavar="FILE.pem",
                   help="serve https with this PEM certificate (chain), with --tls-key: a "
                   "secure context, which a phone's orientation needs off localhost "
                   "(docs/devices.md)")
    p.add_argument("--tls-key", type=Path, metavar="FILE.pem",
                   help="the private key of --tls-cert (PEM)")
    _robot_argument(p)
    _add_foxglove_argument(p)
    p.add_argument("--collect", type=Path, metavar="DIR",
                   help="collect demonstrations into the collection DIR from the page's "
                   "Demonstrations folder: DIR/episodes/*.mcap and a LeRobot dataset "
                   "DIR/lerobot/ that grows (docs/lerobot.md)")
    p.add_argument("--task", default="teleoperation",
                   help='with --collect: the task text of the episodes (default '
                   '"teleoperation"; changeable on the page)')
    p.add_argument("--time-limit", type=_positive_float(0.0, 3600.0, "--time-limit"),
                   default=None, metavar="SECONDS",
                   help="with --collect: an episode over this is marked failed (default: "
                   "none)")


def _add_scenario(sub: Subparsers) -> None:
    from mmteleop.sim.scenario import SCENARIOS

    p = sub.add_parser("scenario", help="run a scripted scenario headless and record it",
                       description="Run a scenario headless (e.g. the paper's Section 3).")
    p.add_argument("name", choices=sorted([*SCENARIOS, "reach", "demo"]),
                   help="scenario name (reach, demo: any robot; the others: the embedded "
                   "robot)")
    p.add_argument("--out", type=Path, required=True, metavar="RUN.mcap",
                   help="MCAP file to write")
    _robot_argument(p)
    p.add_argument("--seed", type=int, default=0,
                   help="demo only: the seed of its random pose (default 0; docs/lerobot.md)")
    p.add_argument("--dt", type=_positive_float(1e-5, 0.1, "--dt"), default=0.001,
                   help="control period in seconds (default 0.001, i.e. 1 kHz)")
    p.add_argument("--plots", type=Path, metavar="DIR", help="also write the figures to DIR")


def _add_export(sub: Subparsers) -> None:
    p = sub.add_parser("export", help="export a recording to CSV, figures, HTML, video or "
                       "LeRobot", description="Export a recording (MCAP) to CSV, figures, an "
                       "offline HTML page, an MP4 video and/or a LeRobot dataset (a folder of "
                       "recordings: one episode each).")
    p.add_argument("recording", type=Path, metavar="REC.mcap",
                   help="a recording (or, with --lerobot only, a folder of them)")
    p.add_argument("--csv", type=Path, metavar="OUT.csv", help="write one row per control step")
    p.add_argument("--plots", type=Path, metavar="DIR", help="write PNG figures (Figs. 4-7)")
    _add_share_options(p)
    _add_lerobot_arguments(p)


def _add_replay(sub: Subparsers) -> None:
    p = sub.add_parser("replay", help="replay a recording in the browser",
                       description="Serve a recording with a timeline; no controller runs.")
    p.add_argument("recording", type=Path, metavar="FILE.mcap")
    p.add_argument("--ghost", type=Path, action="append", default=[], metavar="OTHER.mcap",
                   help="also draw this recording as a ghost robot on the same timeline "
                   "(up to twice; e.g. another controller of a `mmteleop compare` run)")
    p.add_argument("--host", default="127.0.0.1", help="interface to bind (default 127.0.0.1)")
    p.add_argument("--port", type=_port, default=8080, help="TCP port (default 8080)")


def _count(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"--episodes must be an integer, got {text!r}"
                                         ) from None
    if not 1 <= value <= 100_000:
        raise argparse.ArgumentTypeError(f"--episodes must be in [1, 100000], got {text!r}")
    return value


def _add_collect(sub: Subparsers) -> None:
    p = sub.add_parser("collect", help="generate demonstrations into a growing LeRobot "
                       "dataset", description="Generate episodes (docs/lerobot.md) into the "
                       "collection DIR: DIR/episodes/*.mcap, DIR/lerobot/ (LeRobot v3.0, "
                       "grown by one data file per saved episode).")
    p.add_argument("--scenario", required=True, choices=["demo"],
                   help="the generator: demo (random reachable poses, any robot)")
    p.add_argument("--episodes", type=_count, required=True, metavar="N",
                   help="how many episodes to add")
    p.add_argument("--out", type=Path, required=True, metavar="DIR",
                   help="the collection folder (created, or grown: numbering goes on)")
    _robot_argument(p)
    p.add_argument("--seed", type=int, default=0,
                   help="episode i draws from (seed, i) (default 0)")
    p.add_argument("--task", default=None,
                   help='the task text (default "move the tool to the target pose")')
    p.add_argument("--duration", type=_positive_float(0.5, 600.0, "--duration"),
                   default=8.0, help="seconds per episode (default 8)")
    p.add_argument("--dt", type=_positive_float(1e-5, 0.1, "--dt"), default=0.001,
                   help="control period in seconds (default 0.001, i.e. 1 kHz)")
    p.add_argument("--fps", type=_positive_float(1.0, 1000.0, "--fps"), default=50.0,
                   help="frames per second of a new dataset (default 50)")
    p.add_argument("--include-failed", action="store_true", default=None,
                   help="failed episodes go into the dataset too (discarded ones never); "
                   "the collection remembers it")


def _add_dataset(sub: Subparsers) -> None:
    p = sub.add_parser("dataset", help="inspect a collection's dataset",
                       description="Inspect a collection's LeRobot dataset.")
    actions = p.add_subparsers(dest="action", metavar="ACTION", parser_class=_Parser,
                               required=True)
    c = actions.add_parser("check", help="the quality report: per episode and overall",
                           description="Episodes, frames, duration, success rate; constant "
                           "dimensions, action jumps, dropped steps; eps coverage.")
    c.add_argument("dir", type=Path, metavar="DIR",
                   help="a collection (DIR/lerobot) or a LeRobot dataset folder")
    c.add_argument("--k", type=_positive_float(0.5, 1000.0, "--k"), default=8.0,
                   help="an action jump: a frame-to-frame change of the action whose mean "
                   "over its dimensions is above k sigma of the changes (default 8, "
                   "lerobot-doctor's)")
    c.add_argument("--card", action="store_true",
                   help="also (re)write the dataset's README.md card with the report")


def _add_urdf(sub: Subparsers) -> None:
    p = sub.add_parser("urdf", help="regenerate the URDF from the robot parameters",
                       description="Write the URDF generated from a robot parameter file.")
    p.add_argument("--params", type=Path, help="robot TOML (default: the embedded robot)")
    p.add_argument("--out", type=Path, help="URDF to write (default: the embedded URDF)")
    p.add_argument("--check", action="store_true",
                   help="only check that the URDF is up to date (exit 1 if not)")


def _add_bench(sub: Subparsers) -> None:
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
    _bench_robot_arguments(p)


def _add_share_options(p: argparse.ArgumentParser) -> None:
    """``export``'s options for a demonstration: ``--html``, ``--video`` and the clip."""
    p.add_argument("--html", type=Path, metavar="OUT.html",
                   help="write one self-contained HTML page that plays the session offline")
    p.add_argument("--video", type=Path, metavar="OUT.mp4",
                   help="write an MP4 (H.264) video of the session (needs the [video] extra)")
    p.add_argument("--fps", type=_positive_float(1.0, 1000.0, "--fps"), default=None,
                   help="frames per second: of --html and --video (default 30, at most "
                   "120), of the --lerobot dataset (default 50)")
    p.add_argument("--start", type=_positive_float(0.0, 1e7, "--start"), metavar="SECONDS",
                   help="clip from this time [s] after the first recorded step (default 0)")
    p.add_argument("--end", type=_positive_float(0.0, 1e7, "--end"), metavar="SECONDS",
                   help="clip up to this time [s] (default: the end of the recording)")
    p.add_argument("--title", help="title of the HTML page (default: the recording's name)")


def _bench_robot_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--robot", metavar="NAME|FILE.toml", default=None,
                   help="time only this robot's controller step and loop step against its "
                   "Pinocchio floor (embedded, tiago, pr2 or a description)")
    p.add_argument("--scaling", type=Path, metavar="FILE.png", default=None,
                   help="time generated chains of 6-30 joints on a holonomic base and plot "
                   "step and floor against the number of inputs")


def _add_foxglove_argument(p: argparse.ArgumentParser) -> None:
    p.add_argument("--foxglove-port", type=_port, metavar="PORT",
                   help="also stream the robot, target and state to the Foxglove app over "
                   "its WebSocket protocol on 127.0.0.1:PORT (e.g. 8765; needs the "
                   "[foxglove] extra)")
    p.add_argument("--foxglove-public", action="store_true",
                   help="with a --host off loopback, serve the Foxglove stream on that "
                   "interface too, to anybody who can reach it: it needs no token (the "
                   "Foxglove server has no authentication), it is read-only. Without "
                   "this flag, --foxglove-port off loopback is refused")


def _add_lerobot_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--lerobot", type=Path, metavar="DIR",
                   help="write a LeRobot v3.0 dataset to the new folder DIR (needs the "
                   "[lerobot] extra; docs/lerobot.md)")
    # --fps is shared with --html/--video (see _add_share_options)


def _add_compare_parser(sub: Subparsers, scenarios: list[str]) -> None:
    """``mmteleop compare SCENARIO --controllers A,B --out DIR``."""
    from mmteleop.control.controllers import CONTROLLERS

    p = sub.add_parser(
        "compare", help="run several controllers on one scenario and compare them",
        description="Run each controller on the same scenario, record each to DIR/NAME.mcap "
        "and write a per-eps-segment table (compare.md, compare.csv) and an overlay figure "
        "(compare.png). Controllers: " + "; ".join(
            f"{name}: {plugin.description}" for name, plugin in CONTROLLERS.items()))
    p.add_argument("name", choices=scenarios,
                   help="scenario name (reach: any robot; the others: the embedded robot)")
    _robot_argument(p)
    p.add_argument("--controllers", default="weighted,literal,exact-pinv,unweighted",
                   metavar="A,B,...",
                   help="comma-separated controller names (default: weighted,literal,"
                   f"exact-pinv,unweighted; known: {', '.join(CONTROLLERS)})")
    p.add_argument("--out", type=Path, required=True, metavar="DIR",
                   help="folder for the recordings, the table and the figure (created)")
    p.add_argument("--dt", type=_positive_float(1e-5, 0.1, "--dt"), default=0.001,
                   help="control period in seconds (default 0.001, i.e. 1 kHz)")
