"""Who may take control: the operator token and the back-off against guessing it.

On a loopback address the page is only reachable from this machine and anybody who
opens it may drive the robot (no token). Bound to any other interface, viewers still
watch freely, but taking the operator seat needs the token the server printed at start.
:class:`OperatorAccess` is the pure, thread-safe check behind the "Take control" button:

* the token is compared with :func:`hmac.compare_digest` (no timing leak of how many
  leading characters were right);
* every wrong try of a client doubles that client's back-off window (``base``, ``2 base``,
  ``4 base`` ... up to ``max_backoff``); a try inside the window is refused without even
  looking at the token; a correct token clears the client's record;
* :func:`take_control` is the whole decision behind the button: the seat first (an
  occupied seat is refused before any token is looked at), then the token, then the seat
  is taken;
* a correct token is checked *first*: it is never refused by what other clients did
  (issue 11, W1: 25 guessing viewers used to keep the real operator out through the
  global cap). Only the client's own back-off window refuses without looking;
* a client that reconnects gets a new id, so wrong tries are also counted per *source*
  (the remote address, given to :meth:`OperatorAccess.connect`): a client that connected
  while its source is in back-off has to wait that window out before its first try is
  checked, and a wrong try starts at the source's count, not at one. Clients that were
  connected before the source's latest wrong try (an operator whose page was already
  open, on the same machine as the guesser) are not affected;
* a global cap (``global_max_failures`` wrong tries per ``global_window`` seconds, all
  clients together) makes every further *wrong* try start the longest window at once.

This module must not import viser.
"""

from __future__ import annotations

import enum
import hmac
import ipaddress
import secrets
import socket
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from typing import Protocol

TOKEN_BYTES = 16
"""Random bytes in a generated token (128 bits; ``secrets.token_urlsafe``: 22 characters)."""
MAX_TOKEN_LENGTH = 256
"""Longest token accepted on the command line or from the page [characters]."""


class Verdict(enum.Enum):
    """Outcome of one attempt to take control."""

    GRANTED = "granted"
    WRONG_TOKEN = "wrong token"
    THROTTLED = "throttled"


@dataclass(frozen=True)
class AccessDecision:
    """What :meth:`OperatorAccess.check` decided.

    Attributes:
        verdict: Granted, refused (wrong token) or refused without checking (throttled).
        retry_after: Seconds until this client may try again (0 when granted).
        failures: Consecutive wrong tries of this client so far.
    """

    verdict: Verdict
    retry_after: float = 0.0
    failures: int = 0

    @property
    def granted(self) -> bool:
        """True if the token was right."""
        return self.verdict is Verdict.GRANTED


def generate_token() -> str:
    """A fresh random operator token (URL-safe, 128 bits)."""
    return secrets.token_urlsafe(TOKEN_BYTES)


def is_loopback_host(host: str) -> bool:
    """True if ``host`` only listens on this machine (``127.0.0.0/8``, ``::1``, localhost).

    A name is resolved; it counts as loopback only if *every* address it resolves to
    is a loopback address. An unresolvable name is not loopback (the server will fail
    to bind it anyway).
    """
    text = host.strip().strip("[]")
    try:
        return ipaddress.ip_address(text).is_loopback
    except ValueError:
        pass
    try:
        infos = socket.getaddrinfo(text, None, type=socket.SOCK_STREAM)
    except (socket.gaierror, UnicodeError):
        return False
    addrs = {info[4][0] for info in infos}
    try:
        return bool(addrs) and all(ipaddress.ip_address(a).is_loopback for a in addrs)
    except ValueError:  # pragma: no cover - getaddrinfo returned something odd
        return False


def check_token_text(token: str) -> str:
    """Validate a token given on the command line.

    Raises:
        ValueError: empty, too long, or with whitespace / control characters.
    """
    if not token:
        raise ValueError("the operator token must not be empty")
    if len(token) > MAX_TOKEN_LENGTH:
        raise ValueError(f"the operator token must be at most {MAX_TOKEN_LENGTH} characters")
    if any(c.isspace() or not c.isprintable() for c in token):
        raise ValueError("the operator token must not contain spaces or control characters")
    return token


@dataclass
class _Record:
    failures: int = 0
    blocked_until: float = 0.0
    source: str | None = None
    connected_at: float = float("-inf")


@dataclass
class _SourceRecord:
    failures: int = 0
    window_start: float = 0.0
    blocked_until: float = 0.0


class OperatorAccess:
    """Checks operator tokens with per-client exponential back-off. Thread-safe.

    Args:
        token: The operator token; None means no token is needed (loopback).
        base_backoff: Window after the first wrong try [s]; doubles with each further one.
        max_backoff: Longest per-client window [s].
        global_max_failures: Wrong tries of all clients together per ``global_window``
            beyond which every token try is refused until the window has passed.
        global_window: Length of the global window [s].
        clock: Monotonic time source (tests pass a fake one).
    """

    def __init__(
        self,
        token: str | None,
        *,
        base_backoff: float = 1.0,
        max_backoff: float = 60.0,
        global_max_failures: int = 20,
        global_window: float = 60.0,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        if token is not None:
            check_token_text(token)
        if not base_backoff > 0 or not max_backoff >= base_backoff:
            raise ValueError("need 0 < base_backoff <= max_backoff")
        if global_max_failures < 1 or not global_window > 0:
            raise ValueError("need global_max_failures >= 1 and global_window > 0")
        self._token = None if token is None else token.encode("utf-8")
        self.base_backoff = float(base_backoff)
        self.max_backoff = float(max_backoff)
        self.global_max_failures = int(global_max_failures)
        self.global_window = float(global_window)
        self._clock = clock
        self._records: dict[int, _Record] = {}
        self._sources: dict[str, _SourceRecord] = {}
        self._recent_failures: deque[float] = deque()
        self._lock = threading.Lock()
        self.total_failures = 0
        """Wrong or throttled tries since start (for logs and tests)."""

    @property
    def required(self) -> bool:
        """True if taking control needs the token."""
        return self._token is not None

    def backoff_for(self, failures: int) -> float:
        """Window [s] after ``failures`` consecutive wrong tries (0 for none)."""
        if failures <= 0:
            return 0.0
        return min(self.max_backoff, self.base_backoff * 2.0 ** min(failures - 1, 60))

    def connect(self, client_id: int, source: str | None) -> None:
        """Note that ``client_id`` connected now from ``source`` (its remote address).

        Clients never registered count as connected long ago from no known source.
        """
        with self._lock:
            self._records[int(client_id)] = _Record(source=source,
                                                    connected_at=self._clock())

    def check(self, client_id: int, token: object) -> AccessDecision:
        """One attempt of ``client_id`` to take control with ``token`` (any browser value).

        Without a required token every attempt is granted. A non-string token counts as
        a wrong one. In this order: the client's own back-off window (and, for a client
        that connected while its source was in back-off, the source's) refuses without
        looking at the token; a correct token is granted whatever other clients did; a
        wrong one starts the next window (the longest while the global cap is hit).
        """
        if self._token is None:
            return AccessDecision(Verdict.GRANTED)
        now = self._clock()
        with self._lock:
            rec = self._records.setdefault(int(client_id), _Record())
            src = self._sources.get(rec.source) if rec.source is not None else None
            blocked_until = rec.blocked_until
            if src is not None and rec.connected_at >= src.window_start:
                blocked_until = max(blocked_until, src.blocked_until)
            if now < blocked_until:
                self.total_failures += 1
                return AccessDecision(Verdict.THROTTLED, blocked_until - now, rec.failures)
            given = token.encode("utf-8", "replace") if isinstance(token, str) else b""
            given = given.strip()[: MAX_TOKEN_LENGTH * 4]
            if isinstance(token, str) and hmac.compare_digest(given, self._token):
                rec.failures, rec.blocked_until = 0, 0.0
                return AccessDecision(Verdict.GRANTED)
            return self._wrong(rec, now)

    def _wrong(self, rec: _Record, now: float) -> AccessDecision:
        """Count one wrong try of ``rec``'s client (lock held) and start its window."""
        while self._recent_failures and now - self._recent_failures[0] > self.global_window:
            self._recent_failures.popleft()
        self._recent_failures.append(now)
        self.total_failures += 1
        src = None if rec.source is None else self._sources.setdefault(rec.source,
                                                                        _SourceRecord())
        rec.failures += 1
        if src is not None:
            if now >= src.blocked_until + self.max_backoff:  # quiet for long: forgiven
                src.failures = 0
            src.failures += 1
            rec.failures = max(rec.failures, src.failures)
        window = self.backoff_for(rec.failures)
        if len(self._recent_failures) > self.global_max_failures:
            window = self.max_backoff
        rec.blocked_until = now + window
        if src is not None:
            src.window_start, src.blocked_until = now, rec.blocked_until
        return AccessDecision(Verdict.WRONG_TOKEN, window, rec.failures)

    def forget(self, client_id: int) -> None:
        """Drop the per-client record (the client left); its source's record remains."""
        with self._lock:
            self._records.pop(int(client_id), None)

    def __repr__(self) -> str:  # never show the token
        return f"OperatorAccess(required={self.required})"


class Seat(Protocol):
    """What :func:`take_control` needs of the operator seat
    (:class:`~mmteleop.runtime.loop.OperatorSeat`)."""

    @property
    def free(self) -> bool:
        """True when nobody is operating."""
        ...

    def is_operator(self, client_id: int | None) -> bool:
        """True if ``client_id`` holds the seat."""
        ...

    def take_control(self, client_id: int) -> bool:
        """Take the seat if it is free (or already ours); True if so."""
        ...


class TakeOutcome(enum.Enum):
    """Outcome of one press of "Take control"."""

    GRANTED = "granted"
    SEAT_TAKEN = "seat taken"
    WRONG_TOKEN = "wrong token"
    THROTTLED = "throttled"


@dataclass(frozen=True)
class TakeControlResult:
    """What :func:`take_control` decided.

    Attributes:
        outcome: The client now operates, or why not.
        token_checked: True if the token was consulted (the page then clears the field
            it was typed in; it is not when the seat was taken by someone else first).
        retry_after: Seconds until this client may try a token again (wrong token,
            throttled; else 0).
        failures: Consecutive wrong tokens of this client so far.
    """

    outcome: TakeOutcome
    token_checked: bool = False
    retry_after: float = 0.0
    failures: int = 0

    @property
    def granted(self) -> bool:
        """True if the client holds the seat now."""
        return self.outcome is TakeOutcome.GRANTED


def take_control(
    access: OperatorAccess, seat: Seat, client_id: int, token: object
) -> TakeControlResult:
    """One attempt of ``client_id`` to take the operator seat with ``token``.

    In this order: a seat held by another client is refused without looking at the
    token (no token try is spent, no back-off starts); where a token is required it is
    checked (:meth:`OperatorAccess.check`: wrong or throttled tries are refused); then
    the seat is taken, which another client may have done in the meantime.

    Args:
        access: The token check.
        seat: The operator seat; taken here on success.
        client_id: The client pressing the button.
        token: What it typed (any browser value; ignored when no token is required).
    """
    if not seat.free and not seat.is_operator(client_id):
        return TakeControlResult(TakeOutcome.SEAT_TAKEN)
    checked = access.required
    if checked:
        decision = access.check(client_id, token)
        if decision.verdict is Verdict.THROTTLED:
            return TakeControlResult(TakeOutcome.THROTTLED, True, decision.retry_after,
                                     decision.failures)
        if not decision.granted:
            return TakeControlResult(TakeOutcome.WRONG_TOKEN, True, decision.retry_after,
                                     decision.failures)
    if not seat.take_control(client_id):
        return TakeControlResult(TakeOutcome.SEAT_TAKEN, checked)
    return TakeControlResult(TakeOutcome.GRANTED, checked)
