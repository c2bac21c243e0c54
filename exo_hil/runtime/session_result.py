"""What a session produces: its result, the per-cycle log it keeps for the summary,
and the recorder protocol it writes its records to."""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]


class Recorder(Protocol):
    """What the session writes to (see :mod:`exo_hil.runtime.recorder`)."""

    def joint_state(
        self,
        topic: str,
        t_ns: int,
        position: Iterable[float],
        velocity: Iterable[float],
        effort: Iterable[float],
    ) -> None: ...

    def controller(
        self,
        t_ns: int,
        cycle: int,
        phase: str,
        controller: str,
        solve_time_s: float,
        info: dict[str, Any],
    ) -> None: ...

    def drive_states(
        self, nodes: Sequence[int], states: Sequence[str], faults: Sequence[int]
    ) -> None: ...

    def drives(
        self,
        t_ns: int,
        cycle: int,
        command_counter: Sequence[int],
        rejected: int,
        *,
        clamped: Sequence[int] = (),
        drive_clamps: Sequence[int] = (),
        drive_rejects: Sequence[int] = (),
    ) -> None: ...

    def timing(
        self, t_ns: int, cycle: int, phase: str, cycle_time_s: float, jitter_s: float, overruns: int
    ) -> None: ...

    def event(self, t_ns: int, level: str, message: str, name: str = "exo_hil") -> None: ...


class CycleLog:
    """What the session keeps of every ``run`` cycle for the summary: one row a cycle
    of arrays allocated before the loop (:meth:`reserve`, for the run's cycles).

    A realtime loop allocates nothing here: kept as a list of each cycle's arrays, the
    rows made the allocator map a new megabyte every ~1 500 cycles of 8 joints, which
    ``mlockall(MCL_FUTURE)`` populates at once (1.3-1.6 ms, an overrun each time).
    The columns are views of the rows written so far (``len(log)`` of them).
    """

    def __init__(self, n: int) -> None:
        self.n = n
        self._count = 0
        self._t = np.zeros(0)
        self._rows = np.zeros((6, 0, n))
        self._q, self._dq, self._q_ref, self._dq_ref, self._u_cmd, self._u_applied = self._rows

    def __len__(self) -> int:
        return self._count

    def reserve(self, cycles: int) -> None:
        """Room for ``cycles`` rows in all (the rows written so far kept)."""
        if cycles <= len(self._t):
            return
        k = self._count
        t = np.zeros(cycles)
        rows = np.zeros((6, cycles, self.n))
        t[:k] = self._t[:k]
        rows[:, :k] = self._rows[:, :k]
        self._t, self._rows = t, rows
        self._q, self._dq, self._q_ref, self._dq_ref, self._u_cmd, self._u_applied = rows

    def append(
        self,
        t_s: float,
        q: FloatArray,
        dq: FloatArray,
        q_ref: FloatArray,
        dq_ref: FloatArray,
        u_cmd: FloatArray,
        u_applied: FloatArray,
    ) -> None:
        """The row of one cycle (beyond the reserve, the arrays grow: twice the size)."""
        k = self._count
        if k == len(self._t):
            self.reserve(max(2 * k, 1024))
        self._t[k] = t_s
        self._q[k] = q
        self._dq[k] = dq
        self._q_ref[k] = q_ref
        self._dq_ref[k] = dq_ref
        self._u_cmd[k] = u_cmd
        self._u_applied[k] = u_applied
        self._count = k + 1

    @property
    def t_s(self) -> FloatArray:
        """The cycles' times (s), shape (cycles,)."""
        return self._t[: self._count]

    def _column(self, i: int) -> FloatArray:
        out: FloatArray = self._rows[i, : self._count]
        return out

    @property
    def q(self) -> FloatArray:
        """Measured positions (rad), shape (cycles, n); likewise the others."""
        return self._column(0)

    @property
    def dq(self) -> FloatArray:
        return self._column(1)

    @property
    def q_ref(self) -> FloatArray:
        return self._column(2)

    @property
    def dq_ref(self) -> FloatArray:
        return self._column(3)

    @property
    def u_cmd(self) -> FloatArray:
        return self._column(4)

    @property
    def u_applied(self) -> FloatArray:
        return self._column(5)


@dataclass
class SessionResult:
    """Outcome of a session (also what ``--summary-json`` writes)."""

    exit_code: int = 0
    reason: str = "completed"
    cycles: int = 0
    run_cycles: int = 0
    wall_s: float = 0.0
    run_wall_s: float = 0.0
    sim_s: float = 0.0
    period_s: float = 0.0  #: the control period (Δu per sample / period_s = N·m/s)
    clock: str = ""  #: lockstep or realtime (jitter and overruns mean nothing in lockstep)
    joints: list[str] = field(default_factory=list)
    rms_velocity_error: list[float] = field(default_factory=list)
    rms_position_error: list[float] = field(default_factory=list)
    max_abs_u: list[float] = field(default_factory=list)
    max_abs_du: list[float] = field(default_factory=list)
    u_limit: list[float] = field(default_factory=list)
    du_limit: list[float] = field(default_factory=list)
    limit_violations: int = 0
    #: statuses of enabled drives beyond the limits (torque, slew, range, speed)
    drive_report_violations: list[str] = field(default_factory=list)
    #: received frames that were neither a drive's nor the DBC's, or of the master's ids
    foreign_frames: int = 0
    clamps_observed: list[int] = field(default_factory=list)
    drive_clamps: list[int] = field(default_factory=list)
    drive_rejects: list[int] = field(default_factory=list)
    drive_settings: dict[int, dict[str, float]] = field(default_factory=dict)
    rejected_frames: dict[str, int] = field(default_factory=dict)
    frames_sent: int = 0
    frames_received: int = 0
    overruns: int = 0
    jitter_p50_s: float = 0.0
    jitter_p99_s: float = 0.0
    bus_load: float | None = None
    #: the bus actually used: its python-can interface ("auto" resolved) and channel
    interface: str = ""
    channel: str = ""
    #: were the drives simulated ones this session started (``--sim process|inprocess``)?
    drives_simulated: bool = False
    #: per joint: the share of samples with |Δu| at its limit, and of Δu sign flips
    #: (:func:`exo_hil.metrics.chatter`; NaN without samples)
    du_at_limit_share: list[float] = field(default_factory=list)
    du_sign_flip_share: list[float] = field(default_factory=list)
    log_path: str | None = None
    events: list[str] = field(default_factory=list)

    @property
    def realtime_factor(self) -> float:
        """Simulated time over wall time (> 1: faster than real time)."""
        return self.sim_s / self.wall_s if self.wall_s > 0 else 0.0
