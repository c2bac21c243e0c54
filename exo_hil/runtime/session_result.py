"""What a session produces: its result, the per-cycle log it keeps for the summary,
and the recorder protocol it writes its records to."""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np
from numpy.typing import NDArray

from exo_hil.log.timing import NO_PARTS, Parts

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
        self,
        t_ns: int,
        cycle: int,
        phase: str,
        cycle_time_s: float,
        jitter_s: float,
        overruns: int,
        parts: Parts = NO_PARTS,
        cpu_s: float = 0.0,
    ) -> None: ...

    def event(self, t_ns: int, level: str, message: str, name: str = "exo_hil") -> None: ...


class _Column:
    """A column of :class:`CycleLog`: its rows written so far, shape (cycles, n)."""

    def __init__(self, index: int, doc: str) -> None:
        self.index = index
        self.__doc__ = doc

    def __get__(self, log: CycleLog | None, owner: type | None = None) -> FloatArray:
        assert log is not None, "a CycleLog column is read on a log"
        out: FloatArray = log._rows[self.index, : len(log)]
        return out


class CycleLog:
    """What the session keeps of every ``run`` cycle for the summary: one row a cycle
    of arrays allocated before the loop (:meth:`reserve`, for the run's cycles).

    A realtime loop allocates nothing here: kept as a list of each cycle's arrays, the
    rows made the allocator map a new megabyte every ~1 500 cycles of 8 joints, which
    ``mlockall(MCL_FUTURE)`` populates at once (1.3-1.6 ms, an overrun each time).
    The columns are views of the rows written so far (``len(log)`` of them).
    """

    q = _Column(0, "Measured positions (rad).")
    dq = _Column(1, "Measured velocities (rad/s).")
    q_ref = _Column(2, "Reference positions (rad).")
    dq_ref = _Column(3, "Reference velocities (rad/s).")
    u_cmd = _Column(4, "Commanded torques (N·m).")
    u_applied = _Column(5, "Torques the drives reported as applied (N·m).")

    def __init__(self, n: int) -> None:
        self.n = n
        self._count = 0
        self._store(np.zeros(0), np.zeros((6, 0, n)))

    def _store(self, t: FloatArray, rows: FloatArray) -> None:
        self._t, self._rows = t, rows
        # one view per column, for append's row writes
        self._q, self._dq, self._q_ref, self._dq_ref, self._u_cmd, self._u_applied = rows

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
        self._store(t, rows)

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
    #: the master's work a cycle (the cycle less its wait for the next slot), median
    #: and 99th percentile: in realtime the period less it is the cycle's headroom [s]
    work_p50_s: float = 0.0
    work_p99_s: float = 0.0
    #: realtime: the master's loop on the processor, a share of the run's wall time,
    #: and the highest share in a second (0 in lockstep)
    cpu_share: float = 0.0
    cpu_share_peak: float = 0.0
    #: the share its spins were held under, below the kernel's realtime share (0:
    #: not guarded: no SCHED_FIFO, or a kernel that does not throttle)
    duty_limit: float = 0.0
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
