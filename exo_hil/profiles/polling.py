"""The frame pump the profile masters share: handle what the bus has, and wait on a
condition while servicing an in-process virtual exoskeleton (``service``)."""

from __future__ import annotations

import time
from collections.abc import Callable

import can

from exo_hil.errors import SessionInterrupted


class PollingMaster:
    """:meth:`poll` and :meth:`_wait` for a master that handles each frame in
    :meth:`_handle` (set ``bus``, ``service``, ``interrupted`` and ``_now``)."""

    bus: can.BusABC
    service: Callable[[], object] | None
    interrupted: bool
    _now: Callable[[], float]

    def _handle(self, frame: can.Message) -> None:
        raise NotImplementedError

    def poll(self, timeout_s: float = 0.0) -> int:
        """Handle every frame already received (waiting up to ``timeout_s`` for one)."""
        handled = 0
        frame = self.bus.recv(timeout=timeout_s)
        while frame is not None:
            self._handle(frame)
            handled += 1
            frame = self.bus.recv(timeout=0.0)
        return handled

    def _wait(
        self,
        done: Callable[[], bool],
        timeout_s: float,
        step_s: float = 0.002,
        *,
        abortable: bool = False,
    ) -> bool:
        """Poll until ``done()`` or the timeout (``step_s``: the longest wait between
        checks); an ``abortable`` wait (for drives not yet enabled) ends at once with
        SessionInterrupted when :attr:`interrupted` is set (a signal handler set it)."""
        deadline = self._now() + timeout_s
        while not done():
            if abortable and self.interrupted:
                raise SessionInterrupted("interrupted while waiting for the drives")
            remaining = deadline - self._now()
            if remaining <= 0:
                return done()
            if self.service is not None:
                self.service()
                self.poll(0.0)
                if not done():
                    time.sleep(min(step_s, remaining) / 10)
            else:
                self.poll(min(step_s, remaining))
        return True
