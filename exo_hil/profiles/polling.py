"""What the profile masters share: the frame pump (handle what the bus has, send a
cycle's frames, wait on a condition while servicing an in-process virtual exoskeleton,
``service``), the wait for a cycle's statuses, and the counters of what they saw."""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import can

from exo_hil.can.errors import FrameError
from exo_hil.can.messages import DriveState, DriveStatus, Emergency
from exo_hil.errors import SessionInterrupted, StatusTimeoutError


@dataclass
class MasterCounters:
    """What the master saw on the bus (for the summary and the log)."""

    frames_sent: int = 0
    frames_received: int = 0
    rejected: dict[str, int] = field(default_factory=dict)
    consecutive_rejects: int = 0
    emergencies: list[Emergency] = field(default_factory=list)

    def reject(self, err: FrameError) -> None:
        """Count one rejected frame under its check's name."""
        name = type(err).__name__
        self.rejected[name] = self.rejected.get(name, 0) + 1
        self.consecutive_rejects += 1

    @property
    def rejected_total(self) -> int:
        """Rejected frames of every kind."""
        return sum(self.rejected.values())


class PollingMaster:
    """:meth:`poll`, :meth:`_send_frames`, :meth:`_wait` and the statuses' wait for a
    master that handles each frame in :meth:`_handle` (it sets the attributes below)."""

    bus: can.BusABC
    service: Callable[[], object] | None
    interrupted: bool
    _now: Callable[[], float]
    node_ids: tuple[int, ...]
    statuses: list[DriveStatus | None]
    listener: can.Listener | None
    counters: MasterCounters
    _send_batch: Callable[[list[can.Message]], None] | None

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

    def _send_frames(self, frames: Sequence[can.Message]) -> None:
        if self._send_batch is not None and len(frames) > 1:
            self._send_batch(list(frames))
        else:
            for frame in frames:
                self.bus.send(frame)
        if self.listener is not None:
            for frame in frames:
                frame.is_rx = False
                self.listener.on_message_received(frame)
        self.counters.frames_sent += len(frames)
        if self.service is not None:
            self.service()

    def _await_statuses(self, timeout_s: float, what: str, since: str = "") -> list[DriveStatus]:
        """This cycle's status of every drive (``statuses`` emptied by the caller), or
        StatusTimeoutError naming the drives whose ``what`` did not come in time."""

        def complete() -> bool:
            return all(s is not None for s in self.statuses)

        self.poll(0.0)
        if not complete() and not self._wait(complete, timeout_s):
            missing = [n for n, s in zip(self.node_ids, self.statuses, strict=True) if s is None]
            raise StatusTimeoutError(
                f"no {what} from drive(s) {missing} within {timeout_s * 1e3:.0f} ms{since}"
            )
        return [s for s in self.statuses if s is not None]

    def states(self) -> list[DriveState | None]:
        """The drive states from the latest statuses (None where none arrived)."""
        return [s.state if s is not None else None for s in self.statuses]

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
                # held up since the last poll, this process may not have read what came
                # in time: the bus once more before the wait is judged
                self.poll(0.0)
                return done()
            if self.service is not None:
                self.service()
                self.poll(0.0)
                if not done():
                    time.sleep(min(step_s, remaining) / 10)
            else:
                self.poll(min(step_s, remaining))
        return True
