"""The session's state and its cycle on the bus: SYNC, the drives' statuses, the
checks of what the bus shows, the drives' states.

:class:`SessionCycle` is the base of :class:`~exo_hil.runtime.session.Session`; its
bring-up (:mod:`exo_hil.runtime.bringup`), its stop and summary
(:mod:`exo_hil.runtime.shutdown`) and its run loop (:mod:`exo_hil.runtime.session`)
build on it."""

from __future__ import annotations

import logging
import time
from collections.abc import Callable
from typing import Any, cast

import numpy as np

from exo_hil.can.messages import DriveState, FaultBits
from exo_hil.config.limits import config_limits
from exo_hil.config.schema import Config
from exo_hil.control import Controller
from exo_hil.errors import (
    DriveFaultError,
    DriveSettingsChangedError,
    E2EBurstError,
    ExoHilError,
    LogFileError,
)
from exo_hil.log.timing import NO_PARTS, Parts
from exo_hil.profiles import MasterPort
from exo_hil.runtime.clock import Clock
from exo_hil.runtime.last_line import box_rows
from exo_hil.runtime.monitor import BusWatch, EchoCheck, ReportCheck
from exo_hil.runtime.session_result import CycleLog, Recorder, SessionResult

log = logging.getLogger("exo_hil.runtime.session")


#: the session's checks that need more of the drive master than :class:`MasterPort`
#: (the ``exo`` protocol's E2E, authentication and settings digests): name -> the
#: master attributes they use. ``docs/drives.md`` says which profile has which.
MASTER_CHECKS: dict[str, tuple[str, ...]] = {
    # frames of other senders (a second master, a forger), from the ids and E2E of
    # the master's codec; and the silent listen for another master before start-up
    "bus watch": ("codec", "watch", "poll", "service"),
    # every status echoes the E2E counter of the command the drive applied
    "command echo": ("codec", "last_command_counter"),
    # every status (CAN FD) or heartbeat (classic) carries the drive's settings digest
    "settings digests": ("status_digests", "heartbeats"),
}


def unsupported_checks(master: object) -> dict[str, str]:
    """The checks of :data:`MASTER_CHECKS` that ``master`` does not support, with why.

    A master says so itself (``unsupported_checks``: name -> reason, e.g. "CiA 402
    PDOs carry no settings digest"); a check whose attributes the master lacks is not
    applied either, named by what is missing (never an AttributeError mid-session)."""
    declared: dict[str, str] = dict(getattr(master, "unsupported_checks", {}))
    skipped: dict[str, str] = {}
    for name, attrs in MASTER_CHECKS.items():
        why = declared.get(name)
        missing = [a for a in attrs if not hasattr(master, a)]
        if why is None and missing:
            why = f"the drive master ({type(master).__name__}) has no {', '.join(missing)}"
        if why is not None:
            skipped[name] = why
    return skipped


class SessionCycle:
    """The state of a session and one cycle of it on the bus (see the module
    docstring); the parameters are :class:`~exo_hil.runtime.session.Session`'s."""

    def __init__(
        self,
        cfg: Config,
        master: MasterPort,
        controller: Controller,
        recorder: Recorder,
        clock: Clock,
        *,
        controller_name: str = "",
        progress: Callable[[int, int], None] | None = None,
        wall_ns: Callable[[], int] = time.time_ns,
    ) -> None:
        self.cfg = cfg
        self.master = master
        self.controller = controller
        self.recorder = recorder
        self.clock = clock
        self.controller_name = controller_name or cfg.controller.name
        self.progress = progress
        self.n = cfg.robot.n
        self.period_s = cfg.timing.period_s
        self._t0_ns = wall_ns()
        self.cycle = 0
        self.phase = "startup"
        self.result = SessionResult(joints=list(cfg.robot.joints))
        self.log = CycleLog(self.n)
        self._u_prev = np.zeros(self.n)
        self.limits = config_limits(cfg)
        self._u_min = np.array(self.limits.u_min)
        self._u_max = np.array(self.limits.u_max)
        self._du_min = np.array(self.limits.du_min)
        self._du_max = np.array(self.limits.du_max)
        #: the same per joint, for the command's fast path (:mod:`.last_line`)
        self._box = box_rows(
            self.limits.u_min, self.limits.u_max, self.limits.du_min, self.limits.du_max
        )
        #: the last controller info's layout and its full ψ̂ entries (Session._psi_keys)
        self._psi_layout: tuple[tuple[str, int], ...] = ()
        self._psi_found: tuple[str, ...] = ()
        self._last_q = np.zeros(self.n)
        self._last_dq = np.zeros(self.n)
        self._last_applied = np.zeros(self.n)
        self._states: list[DriveState | None] = [None] * self.n
        self._faults = [FaultBits.NONE] * self.n
        self._psi_diagonal = cfg.log.psi == "diagonal"
        self._record_drive_states()
        self._interrupted = False
        #: a failure found outside the loop's own calls (the log, written from an
        #: event), raised at the next cycle so that it ends in a safe stop
        self._stop_reason: ExoHilError | None = None
        self._sync_pending = False
        #: when the current cycle's statuses were read, its command sent and the next
        #: SYNC sent (``perf_counter``): where its time went, in ``/timing``
        self._marks = [0.0, 0.0, 0.0]
        #: the longest cycle logged so far: its time, its parts and its processor time
        #: (``/timing``'s; the last 0 in lockstep) [s]
        self.longest: tuple[float, Parts, float] = (0.0, NO_PARTS, 0.0)
        #: the master's work in each cycle logged: the cycle less its slot wait [s]
        self.work_s: list[float] = []
        #: realtime: this thread's processor clock, and its reading at the last
        #: ``/timing`` (a cycle held off the processor shows as wall time without it)
        self._cpu_clock = time.thread_time if cfg.timing.clock == "realtime" else None
        self._cpu_at = 0.0
        #: realtime: each cycle logged, its time and its processor time [s]
        self.on_cpu: list[tuple[float, float]] = []
        #: per joint, the settings digest of the values read back (None: not yet read)
        self._digests: list[int] | None = None
        self._init_monitor()

    def _init_monitor(self) -> None:
        """The per-cycle checks of what the bus shows (:mod:`exo_hil.runtime.monitor`).

        The drives' own reports (:class:`ReportCheck`) are checked on every profile;
        the checks of :data:`MASTER_CHECKS` only where the master supports them (see
        :func:`unsupported_checks`; ``docs/drives.md`` says which profile has which)."""
        self.skipped_checks = unsupported_checks(self.master)
        master: Any = self.master  # the checks below use more of it than MasterPort
        self.reports = ReportCheck(self.cfg, self.master.status_lsb)
        self.watch: BusWatch | None = None
        if "bus watch" not in self.skipped_checks:
            self.watch = BusWatch(master.codec, channel=self.cfg.bus.channel)
            master.watch = self.watch
        self.echo: EchoCheck | None = None
        if "command echo" not in self.skipped_checks:
            self.echo = EchoCheck(self.cfg, master.codec.counter_modulus)
        self._echo_on = False  #: from the drives' enable on: statuses echo our commands
        self._bus_lost = False

    def _check_bus(self, statuses: list[Any]) -> None:
        """Every cycle but in the safe stop: other senders, the drives' own reports of
        torque, slew, range and speed, and the command counters they echo."""
        if self.phase == "stop":
            return
        if self.watch is not None:
            self.watch.check()
        self.reports.check(statuses, self.now_ns())
        if self._echo_on and self.echo is not None:
            self.echo.check(statuses, cast(Any, self.master).last_command_counter)

    def now_ns(self, cycle: int | None = None) -> int:
        """Log time: the session start plus the time of the current cycle's period, or
        of ``cycle``'s (in realtime the periods lost to overruns count too)."""
        k = self.cycle if cycle is None else cycle
        return self._t0_ns + round((k + self.clock.skipped) * self.period_s * 1e9)

    def event(self, level: str, message: str, *, echo: bool = True) -> None:
        """Record an event in the log, the result and (``echo``) the Python log.

        Never raises: a log that can no longer be written stops the session at the
        next cycle (a safe stop, which itself records events)."""
        try:
            self.recorder.event(self.now_ns(), level, message)
        except LogFileError as err:
            if self._stop_reason is None:
                self._stop_reason = err
        self.result.events.append(message)
        if echo:
            getattr(log, "warning" if level in ("warning", "error", "fatal") else "info")(message)

    def interrupt(self) -> None:
        """Ask the session to stop safely at the next cycle (signal handlers call this);
        a wait for the drives (before any is enabled) ends at once."""
        self._interrupted = True
        self.master.interrupted = True

    def _start_cycle(self) -> None:
        """Wait for the cycle's slot and send its SYNC (the drives sample and answer)."""
        self.clock.wait_cycle(self.cycle)
        self.master.send_sync()
        self._sync_pending = True

    def _sync_and_read(self) -> None:
        """This cycle's SYNC (unless already sent) and statuses; update the measured state."""
        master = self.master
        if not self._sync_pending:
            self._start_cycle()
        self._sync_pending = False
        statuses = master.collect_statuses(self.cfg.session.status_timeout_s)
        q, dq, applied = self._last_q, self._last_dq, self._last_applied
        for i, st in enumerate(statuses):
            q[i] = st.position_rad
            dq[i] = st.velocity_rad_s
            applied[i] = st.torque_nm
            if st.state != self._states[i] or st.faults != self._faults[i]:
                self._on_drive_change(i, st.state, st.faults)
        if self._digests is not None:
            self._check_digests(statuses)
        self._check_bus(statuses)
        if master.counters.consecutive_rejects >= self.cfg.session.e2e_error_burst:
            raise E2EBurstError(
                f"{master.counters.consecutive_rejects} frames in a row failed the E2E checks "
                f"({master.counters.rejected})"
            )
        self.cycle += 1

    def _check_digests(self, statuses: list[Any]) -> None:
        """Every cycle: the drives' settings are still those read back (the digest in
        each status on CAN FD, in each heartbeat on classic CAN)."""
        digests = self._digests
        assert digests is not None
        master: Any = self.master  # "settings digests" is not in skipped_checks
        if master.status_digests:
            got = [st.settings_digest for st in statuses]
        else:
            beats = master.heartbeats
            nodes = self.cfg.robot.node_ids
            got = [
                beats[n].settings_digest if n in beats else d
                for n, d in zip(nodes, digests, strict=True)
            ]
        if got != digests:
            i = next(k for k, (a, b) in enumerate(zip(got, digests, strict=True)) if a != b)
            raise DriveSettingsChangedError(
                f"drive {self.cfg.robot.node_ids[i]} ({self.cfg.robot.joints[i]}) settings "
                f"changed during the session (digest 0x{got[i]:04X}, read back 0x{digests[i]:04X})"
            )

    def _record_drive_states(self) -> None:
        self.recorder.drive_states(
            self.cfg.robot.node_ids,
            [s.name if s else "?" for s in self._states],
            [int(f) for f in self._faults],
        )

    def _on_drive_change(self, i: int, state: DriveState, faults: FaultBits) -> None:
        node = self.cfg.robot.node_ids[i]
        old = self._states[i]
        self._states[i] = state
        self._faults[i] = faults
        self._record_drive_states()
        text = (
            f"drive {node} ({self.cfg.robot.joints[i]}): {old.name if old else '-'} → {state.name}"
        )
        if faults:
            text += f", faults {faults!r}"
        self.event("error" if state is DriveState.FAULT else "info", text)

    def _require_enabled(self) -> None:
        if self._states.count(DriveState.ENABLED) == self.n:  # every cycle: the usual case
            return
        bad = [
            (self.cfg.robot.node_ids[i], s)
            for i, s in enumerate(self._states)
            if s is not DriveState.ENABLED
        ]
        if bad:
            node, state = bad[0]
            i = self.cfg.robot.node_ids.index(node)
            faults = self._faults[i]
            named = f" ({faults!r})" if faults else ""
            raise DriveFaultError(
                f"drive {node} ({self.cfg.robot.joints[i]}) went to {state.name if state else '?'}"
                f"{named} during the {self.phase} phase"
            )
