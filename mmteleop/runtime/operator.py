"""Operator arbitration: exactly one operator among many viewers."""

from __future__ import annotations

import threading


class OperatorSeat:
    """Who may command the robot: exactly one operator among many viewers.

    The first client to connect becomes the operator (unless ``auto_assign`` is False,
    e.g. when taking control needs a token); when the operator leaves or releases, the
    seat is free and any client may :meth:`take_control`. Thread-safe.

    Args:
        auto_assign: Give the free seat to a client as soon as it connects.
    """

    def __init__(self, auto_assign: bool = True) -> None:
        self._operator: int | None = None
        self._lock = threading.Lock()
        self.auto_assign = bool(auto_assign)

    @property
    def operator(self) -> int | None:
        """Client id of the operator, or None when the seat is free."""
        return self._operator

    @property
    def free(self) -> bool:
        """True when nobody is operating."""
        return self._operator is None

    def connect(self, client_id: int) -> bool:
        """A client arrived; it becomes operator if the seat is free (and
        ``auto_assign``). Returns True if so."""
        if not self.auto_assign:
            return False
        return self.take_control(client_id)

    def take_control(self, client_id: int) -> bool:
        """Become operator if the seat is free (or already held by this client)."""
        with self._lock:
            if self._operator is None or self._operator == client_id:
                self._operator = client_id
                return True
            return False

    def release(self, client_id: int) -> bool:
        """Give up the seat. Returns True if ``client_id`` was the operator."""
        with self._lock:
            if self._operator == client_id:
                self._operator = None
                return True
            return False

    def disconnect(self, client_id: int) -> bool:
        """A client left; same as :meth:`release`."""
        return self.release(client_id)

    def is_operator(self, client_id: int | None) -> bool:
        """True if ``client_id`` currently holds the seat."""
        return client_id is not None and self._operator == client_id
