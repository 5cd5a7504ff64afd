"""The served app in a child process that reports every step it runs, for fault tests.

Run as a script (``python tests/_served_child.py PORT RECORD RATE``), it serves
:class:`mmteleop_app.teleop.TeleopApp` on 127.0.0.1 exactly as ``mmteleop serve --record``
does (same loop, display thread, recorder and scheduling) and writes one line
``steps N`` to stdout after each control step, where ``N`` is the loop's own
``step_count``: every step counted has been handed to the recorder before it is
counted (:meth:`ControlLoop._tick` writes, then counts). A test can then SIGKILL the
child and compare the last count with what the recovered file holds.

In the test process, :class:`ServedChild` starts the script and follows its reports.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
STEPS_PREFIX = "steps "
SERVING_LINE = "serving"


class ServedChild:
    """A child process serving the app on ``port`` and recording to ``record``.

    Its stdout is read on a thread of the test process, so the test never blocks on the
    pipe and sees every report, including the ones written just before a SIGKILL (they
    stay in the pipe until read).

    Args:
        port: Port on 127.0.0.1.
        record: MCAP file the session records to from its first step.
        rate: Control rate [Hz].
        new_session: Start it in a session (and process group) of its own, as ``setsid``
            does, so that :meth:`kill_group` can kill it with every process it started.
        loop_process: Run the loop in a process of its own, as ``serve`` does by default
            (the reports then come from the page's process, as the ring publishes them).
    """

    def __init__(self, port: int, record: Path, rate: float, new_session: bool = False,
                 loop_process: bool = False) -> None:
        env = dict(os.environ,
                   PYTHONPATH=str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", ""))
        self.proc = subprocess.Popen(
            [sys.executable, str(Path(__file__).resolve()), str(port), str(record), str(rate),
             "process" if loop_process else "thread"],
            cwd=record.parent, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
            text=True, start_new_session=new_session,
        )
        self.other_lines: list[str] = []
        self._count = -1
        self._serving = threading.Event()
        self._cond = threading.Condition()
        self._reader = threading.Thread(target=self._read, daemon=True, name="child-stdout")
        self._reader.start()

    def _read(self) -> None:
        assert self.proc.stdout is not None
        for line in self.proc.stdout:
            if line.startswith(STEPS_PREFIX):
                with self._cond:
                    self._count = int(line[len(STEPS_PREFIX):])
                    self._cond.notify_all()
            else:
                self.other_lines.append(line)
                if line.strip() == SERVING_LINE:
                    self._serving.set()
        with self._cond:
            self._cond.notify_all()

    @property
    def last_count(self) -> int:
        """The last step count the child reported (-1 before the first report)."""
        return self._count

    def wait_for_steps(self, n: int, timeout: float) -> bool:
        """Block until the child reported ``n`` steps (False: timeout or the child ended)."""
        with self._cond:
            return self._cond.wait_for(
                lambda: self._count >= n or not self._reader.is_alive(), timeout
            ) and self._count >= n

    def kill(self, timeout: float = 30.0) -> int:
        """SIGKILL the child, read its last reports; returns its last step count."""
        self.proc.kill()
        self.proc.wait(timeout)
        self._reader.join(timeout)
        return self._count

    def kill_group(self, timeout: float = 30.0) -> int:
        """SIGKILL the child's whole process group (``kill -9 -PGID``; needs
        ``new_session``), read its last reports; returns its last step count."""
        os.killpg(self.proc.pid, signal.SIGKILL)
        self.proc.wait(timeout)
        self._reader.join(timeout)
        return self._count

    def output(self) -> str:
        """Everything the child printed except its step reports."""
        return "".join(self.other_lines)

    def close(self) -> None:
        """Kill the child if it still runs (idempotent)."""
        if self.proc.poll() is None:
            self.kill()
        if self.proc.stdout is not None:
            self.proc.stdout.close()


def _report_steps(loop: object) -> None:
    """Write ``steps N`` after every step of ``loop`` (straight to fd 1: no buffering)."""
    wait_steps = loop.wait_steps  # type: ignore[attr-defined]
    while True:
        if wait_steps(1, timeout=1.0):
            os.write(1, f"{STEPS_PREFIX}{loop.step_count}\n".encode())  # type: ignore[attr-defined]


def main(argv: list[str]) -> None:
    """Serve until killed: ``PORT RECORD RATE [process|thread]``."""
    from mmteleop_app.teleop import TeleopApp

    port, record, rate = int(argv[0]), Path(argv[1]), float(argv[2])
    loop_process = len(argv) > 3 and argv[3] == "process"
    app = TeleopApp(host="127.0.0.1", port=port, rate=rate, record=record,
                    loop_process=loop_process)
    threading.Thread(target=_report_steps, args=(app.loop,), daemon=True,
                     name="step-reporter").start()
    print(SERVING_LINE, flush=True)
    app.run_forever()


if __name__ == "__main__":
    main(sys.argv[1:])
