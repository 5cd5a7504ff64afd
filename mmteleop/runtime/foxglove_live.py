"""Live Foxglove: the running loop's state, ``/tf``, ``/joint_states``, ``/scene`` and
the meshes streamed to the Foxglove app over its WebSocket protocol
(``serve --foxglove-port``), for any robot (the embedded one, TIAGo, PR2, a ``FILE.toml``).

A publisher thread of its own, never the control thread: at :attr:`FoxgloveLive.rate`
it takes the loop's latest state (a reference read), lets a control step that is due go
first (:meth:`~mmteleop.runtime.loop.ControlLoop.yield_to_step`) and logs the messages
of :class:`~mmteleop.io.foxglove.FoxgloveChannels` (the recordings' very messages) and
the state through ``foxglove-sdk``'s WebSocket server (Rust; the ``[foxglove]`` extra),
bound to 127.0.0.1 (off loopback only if the user asks: it needs no token, see
the trust model in docs/reliability.md). Log times are the wall clock; the state's ``t``
is the simulation's clock. The meshes (:data:`~mmteleop.io.foxglove.MESHES_TOPIC`, a URDF with
meshes only) are sent once when the publisher starts and again whenever a client
subscribes to them, not every second: a client that subscribes late still gets them.
"""

from __future__ import annotations

import json
import logging
import threading
import time
from typing import TYPE_CHECKING, Any

import orjson

from mmteleop.exceptions import UsageError, one_line
from mmteleop.io.foxglove import (
    JOINTS_TOPIC,
    MESHES_TOPIC,
    SCENE_TOPIC,
    TF_TOPIC,
    FoxgloveChannels,
    foxglove_robot,
    foxglove_schema,
)
from mmteleop.state import SCHEMA_NAME, STATE_TOPIC, encode_json_batch, state_json_schema

if TYPE_CHECKING:
    from mmteleop.runtime.client import LoopClient

logger = logging.getLogger(__name__)

EXTRA = 'live Foxglove needs foxglove-sdk: pip install -e ".[foxglove]"'
_NEED = 2e-4
"""About how long one round of messages holds the GIL [s] (announced to the loop)."""


class FoxgloveLive:
    """Streams a running :class:`~mmteleop.runtime.loop.ControlLoop` to Foxglove.

    Args:
        loop: The loop whose :attr:`~mmteleop.runtime.loop.ControlLoop.latest` state is
            published.
        port: TCP port of the WebSocket server (0: any free one, see :attr:`port`).
        host: Interface to bind.
        rate: Publishing rate [Hz] of the state, ``/tf`` and ``/joint_states``.
        scene_period: Period of ``/scene`` [s].
    """

    def __init__(self, loop: LoopClient, port: int = 8765, host: str = "127.0.0.1",
                 rate: float = 50.0, scene_period: float = 1.0) -> None:
        if not 0 < rate <= 1000:
            raise ValueError(f"rate must be in (0, 1000] Hz, got {rate!r}")
        self.loop = loop
        self.host, self.rate, self.scene_period = host, float(rate), float(scene_period)
        self._requested_port = int(port)
        self._messages = FoxgloveChannels(robot=foxglove_robot(loop.robot))
        self._meshes_due = threading.Event()
        """Set when the meshes are to be (re)sent: at start, and when a client subscribes."""
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._server: Any = None
        self._context: Any = None
        self._channels: dict[str, Any] = {}
        self.n_published = 0
        """Rounds of messages published so far."""

    def start(self) -> FoxgloveLive:
        """Start the server and the publisher thread.

        Raises:
            UsageError: foxglove-sdk is not installed, or the server cannot listen.
        """
        try:
            import foxglove
        except ImportError:
            raise UsageError(EXTRA) from None
        context = self._context = foxglove.Context()  # kept: its channels close with it
        due = self._meshes_due

        from foxglove.websocket import ServerListener

        class _Listener(ServerListener):  # type: ignore[misc]
            def on_subscribe(self, client: Any, channel: Any) -> None:
                if channel.topic == MESHES_TOPIC:
                    due.set()

        try:
            self._server = foxglove.start_server(name="mmteleop", host=self.host,
                                                 port=self._requested_port, context=context,
                                                 server_listener=_Listener())
        except Exception as exc:  # the SDK raises its own error types
            raise UsageError(f"cannot serve Foxglove on {self.host}:{self._requested_port}: "
                             f"{one_line(exc)}") from None
        schemas = {STATE_TOPIC: (SCHEMA_NAME, state_json_schema()),
                   TF_TOPIC: ("foxglove.FrameTransforms", foxglove_schema("FrameTransforms")),
                   SCENE_TOPIC: ("foxglove.SceneUpdate", foxglove_schema("SceneUpdate")),
                   JOINTS_TOPIC: ("foxglove.JointStates", foxglove_schema("JointStates"))}
        if self._messages.robot.has_meshes:
            schemas[MESHES_TOPIC] = ("foxglove.SceneUpdate", foxglove_schema("SceneUpdate"))
            self._meshes_due.set()
        for topic, (name, schema) in schemas.items():
            self._channels[topic] = foxglove.Channel(
                topic, message_encoding="json", context=context,
                schema=foxglove.Schema(name=name, encoding="jsonschema",
                                       data=json.dumps(schema).encode()))
        self._thread = threading.Thread(target=self._run, name="mmteleop-foxglove",
                                        daemon=True)
        self._thread.start()
        logger.info("Foxglove live on ws://%s:%d", self.host, self.port)
        return self

    @property
    def port(self) -> int:
        """The port the server listens on."""
        return int(self._server.port) if self._server is not None else self._requested_port

    def stop(self) -> None:
        """Stop publishing and the server (idempotent)."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(2.0)
            self._thread = None
        if self._server is not None:
            self._server.stop()
            self._server = None

    def _run(self) -> None:
        period = 1.0 / self.rate
        next_at = time.monotonic()
        last_scene = -float("inf")
        last = None
        while not self._stop.wait(max(0.0, next_at - time.monotonic())):
            next_at += period
            state = self.loop.latest
            now = time.monotonic()
            meshes = self._meshes_due.is_set()
            if state is last and now - last_scene < self.scene_period and not meshes:
                continue
            self.loop.yield_to_step(_NEED)
            try:
                log_time = time.time_ns()
                if meshes:
                    self._meshes_due.clear()
                    update = self._messages.robot.mesh_update(log_time, self.loop.yield_to_step)
                    if update is not None:
                        self._log(MESHES_TOPIC, update, log_time)
                if now - last_scene >= self.scene_period:
                    last_scene = now
                    self._log(SCENE_TOPIC, self._messages.scene_update(log_time), log_time)
                if state is not last:
                    last = state
                    self._channels[STATE_TOPIC].log(encode_json_batch([state])[0],
                                                    log_time=log_time)
                    self._log(TF_TOPIC, self._messages.frame_transforms(state, log_time),
                              log_time)
                    self._log(JOINTS_TOPIC, self._messages.joint_states(state, log_time),
                              log_time)
                self.n_published += 1
            except Exception:  # never let a bad state end the stream
                logger.exception("Foxglove live: publishing failed")

    def _log(self, topic: str, message: dict[str, Any], log_time: int) -> None:
        self._channels[topic].log(orjson.dumps(message), log_time=log_time)
