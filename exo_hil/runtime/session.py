"""The HIL session: a drive master running a therapy trajectory cycle by cycle.

Phases, as a real drive master runs them:

1. ``startup``  wait for every drive (heartbeat or status); read back each drive's
   limits and settings and refuse to start if any is looser than the configured
   safety limits (or a defect-injection switch is on); enable (DISABLED → READY →
   ENABLED) with zero torque.
2. ``move``     move smoothly (quintic) to the configured start pose, if not there.
3. ``run``      the trajectory: SYNC → statuses → controller step → commands.
4. ``rampdown`` torque ramps to zero within the rate limit, then the drives are
   disabled.

Any drive fault, status timeout (dead peer), burst of E2E errors, controller
exception, non-finite command, or Ctrl-C → a safe stop of every drive (quick stop;
e-stop broadcast when the drives do not confirm), then the log is finalized and the
result's exit code says why.
"""

from __future__ import annotations

import contextlib
import gc
import math
import time
from typing import Any

import can
import numpy as np

from exo_hil.can.messages import ControlWord
from exo_hil.control import Controller, Observation
from exo_hil.errors import (
    BusLostError,
    ControllerFaultError,
    DriveFaultError,
    ExoHilError,
    SessionError,
    SessionInterrupted,
)
from exo_hil.runtime.bringup import READBACK, STOP_MODES, BringUp
from exo_hil.runtime.last_line import last_line
from exo_hil.runtime.session_cycle import MASTER_CHECKS, SessionCycle, log, unsupported_checks
from exo_hil.runtime.session_result import CycleLog, FloatArray, Recorder, SessionResult
from exo_hil.runtime.shutdown import Shutdown
from exo_hil.runtime.trajectory import QuinticMove, Reference, ReferenceRows, therapy_trajectory

__all__ = [
    "MASTER_CHECKS",
    "READBACK",
    "STOP_MODES",
    "Controller",
    "CycleLog",
    "DriveFaultError",
    "Recorder",
    "Session",
    "SessionCycle",
    "SessionError",
    "SessionResult",
    "unsupported_checks",
]

_FLOAT = np.dtype(float)

#: set by :func:`freeze_long_lived`: the process keeps its own frozen state frozen
_process_froze = False


def freeze_long_lived() -> None:
    """Freeze, for good, everything alive now: the imports of a process that runs many
    sessions one after the other (a sweep's session server). Each later session's
    collection before its first cycle then walks only its own objects, and the session
    neither freezes nor unfreezes (its objects stay collectable after it)."""
    global _process_froze
    gc.collect()
    gc.freeze()
    _process_froze = True


class Session(BringUp, Shutdown):
    """Runs one session of ``cfg`` through ``master`` with ``controller``.

    Parameters
    ----------
    cfg
        The resolved configuration.
    master
        The drive master on the session's bus.
    controller
        The control law (any :class:`Controller`).
    recorder
        Where the per-cycle records go (an MCAP recorder or a null one).
    clock
        Lockstep or realtime pacing.
    progress
        Called with (cycles done, cycles total) every 100 run cycles.
    """

    def _step(self, ref: Reference, ref_next_dq: FloatArray, t_s: float) -> None:
        """One control cycle: SYNC, statuses, controller, command; the times each part
        ended go to :attr:`_marks` (statuses read, command sent, next SYNC sent)."""
        marks = self._marks
        self._sync_and_read()
        self._require_enabled()
        marks[0] = time.perf_counter()
        obs = Observation(
            t_s=t_s,
            q_rad=self._last_q.copy(),
            dq_rad_s=self._last_dq.copy(),
            u_applied_nm=self._last_applied.copy(),
            q_ref_rad=ref.q_rad,
            dq_ref_rad_s=ref.dq_rad_s,
            ddq_ref_rad_s2=ref.ddq_rad_s2,
            dq_ref_next_rad_s=ref_next_dq,
        )
        t_solve = time.perf_counter()
        try:
            raw = self.controller.update(obs)
            if getattr(raw, "dtype", _FLOAT).kind == "c":  # float() would drop its imaginary part
                raise ControllerFaultError(f"controller produced a complex command {raw!r}")
            u = np.asarray(raw, dtype=float)
        except ControllerFaultError:
            raise
        except ExoHilError as err:
            raise ControllerFaultError(f"controller failed: {err}") from err
        except Exception as err:  # any bug in a control law must end in a safe stop
            raise ControllerFaultError(f"controller raised {type(err).__name__}: {err}") from err
        solve_s = time.perf_counter() - t_solve
        if u.shape != (self.n,):
            raise ControllerFaultError(
                f"controller produced a command of shape {u.shape}, expected ({self.n},)"
            )
        cmd = u.tolist()
        if not all(map(math.isfinite, cmd)):
            raise ControllerFaultError(f"controller produced a non-finite command {cmd}")
        # last line of defence: never send a torque outside the configured box
        # (:func:`~exo_hil.runtime.last_line.last_line_reference`, on floats)
        cmd = last_line(cmd, self._u_prev.tolist(), self._box)
        u = self._u_prev = np.array(cmd)
        # start the next cycle at once, and log this one while the drives work
        if self.clock.overlaps_sync:
            self.master.send_torques(cmd, ControlWord.ENABLE, then_sync=True)
            self._sync_pending = True
            marks[1] = marks[2] = time.perf_counter()
        else:
            self.master.send_torques(cmd, ControlWord.ENABLE)
            marks[1] = time.perf_counter()
            self._start_cycle()
            marks[2] = time.perf_counter()
        self._log_cycle(t_s, obs, u, solve_s)

    def _log_cycle(self, t_s: float, obs: Observation, u: FloatArray, solve_s: float) -> None:
        t_ns = self.now_ns()
        rec = self.recorder
        applied = obs.u_applied_nm if obs.u_applied_nm is not None else u
        rec.joint_state("/joint_states", t_ns, obs.q_rad, obs.dq_rad_s, applied)
        rec.joint_state("/joint_targets", t_ns, obs.q_ref_rad, obs.dq_ref_rad_s, u)
        try:
            info = self.controller.info()
        except Exception as err:  # a control law's bug: a controller fault (exit 7)
            raise ControllerFaultError(
                f"controller info() raised {type(err).__name__}: {err}"
            ) from err
        if self._psi_diagonal:
            step = self.n + 1
            for key in self._psi_keys(info):
                value = info[key]
                if isinstance(value, list):  # (the layout says so)
                    info[key] = value[::step]  # row-major n×n -> its diagonal
        rec.controller(t_ns, self.cycle, self.phase, self.controller_name, solve_s, info)
        # state names and fault bits only change on events (_record_drive_states)
        statuses = self.master.statuses
        counters = [s.command_counter if s else 0 for s in statuses]
        rec.drives(t_ns, self.cycle, counters, self.master.counters.rejected_total)
        if self.phase == "run":
            self.log.append(
                t_s, obs.q_rad, obs.dq_rad_s, obs.q_ref_rad, obs.dq_ref_rad_s, u, applied
            )

    def _psi_keys(self, info: dict[str, Any]) -> tuple[str, ...]:
        """The entries of ``info`` that are full ψ̂ matrices (``psi*``, n² floats),
        looked up again only when the info's layout (its keys and their lengths)
        changes: a controller's info has the same layout every cycle."""
        layout = tuple(
            (key, len(value) if isinstance(value, list) else -1) for key, value in info.items()
        )
        if layout != self._psi_layout:
            nn = self.n * self.n
            self._psi_layout = layout
            self._psi_found = tuple(
                key for key, length in layout if key.startswith("psi") and length == nn
            )
        return self._psi_found

    def _timing(self, started: float, ended: float, cycle: int) -> None:
        """Cycle ``cycle``'s ``/timing``: it ran from ``started`` to ``ended``
        (``perf_counter``), its parts ended at :attr:`_marks`."""
        read_at, sent_at, synced_at = self._marks
        cycle_s = ended - started
        parts = (read_at - started, sent_at - read_at, synced_at - sent_at, ended - synced_at)
        cpu_s = 0.0
        if self._cpu_clock is not None:  # one reading a cycle: 1-2 µs, realtime only
            cpu_at = self._cpu_clock()
            cpu_s, self._cpu_at = cpu_at - self._cpu_at, cpu_at
            self.on_cpu.append((cycle_s, cpu_s))
        if cycle_s > self.longest[0]:
            self.longest = (cycle_s, parts, cpu_s)
        self.work_s.append(cycle_s - parts[2])
        jitter = self.clock.stats.jitter_s
        self.recorder.timing(
            self.now_ns(cycle),
            cycle,
            self.phase,
            cycle_s,
            jitter[-1] if jitter else 0.0,
            self.clock.stats.overruns,
            parts,
            cpu_s,
        )

    def _timing_of_a_stop(self, started: float, cycle: int) -> None:
        """The ``/timing`` of a cycle that ended in a stop (a fault seen in its statuses,
        a status timeout, a controller fault): the parts it finished, and the rest of its
        time in the part it stopped in, so the stop's own cycle is explained too."""
        ended = time.perf_counter()
        self._marks = [m if m >= started else ended for m in self._marks]
        # a log that cannot be written is the stop's to report, not this record's
        with contextlib.suppress(Exception):
            self._timing(started, ended, cycle)

    def _follow(self, refs: ReferenceRows, cycles: int) -> None:
        """Run ``cycles`` cycles along ``refs``."""
        period = self.period_s
        if self._cpu_clock is not None:
            self._cpu_at = self._cpu_clock()
        for k in range(cycles):
            if self._stop_reason is not None:
                raise self._stop_reason
            if self._interrupted:
                raise SessionInterrupted("interrupted: safe stop")
            t = k * period
            t_cycle = time.perf_counter()
            number = self.cycle + 1  # this cycle's (its statuses read count it)
            ref, dq_next = refs.at(k)
            try:
                self._step(ref, dq_next, t)
            except Exception:
                self._timing_of_a_stop(t_cycle, number)
                raise
            self._timing(t_cycle, time.perf_counter(), self.cycle)
            if self.phase == "run":
                self.result.run_cycles += 1
                if self.progress is not None and k % 100 == 0:
                    self.progress(k, cycles)

    def _move_to_start(self) -> None:
        q0 = np.array(self.cfg.robot.start_pose_rad)
        distance = float(np.max(np.abs(q0 - self._last_q)))
        if distance < 1e-3 or self.cfg.session.start_move_s <= 0:
            return
        self.phase = "move"
        self.event("info", f"moving to the start pose ({distance:.3f} rad away)")
        move = QuinticMove(self._last_q.copy(), q0, self.cfg.session.start_move_s)
        cycles = round(self.cfg.session.start_move_s / self.period_s) + 1
        self._follow(ReferenceRows(move, self.period_s, cycles), cycles)

    def _therapy(self) -> tuple[ReferenceRows, int]:
        """The therapy trajectory's reference, sampled ahead for the run.

        Sampled before the drives are enabled: the first 65 536 cycles at once take
        longer than a realtime drive's command watchdog (21 ms for 60 s of 5 joints).
        """
        cfg = self.cfg
        traj = therapy_trajectory(
            cfg.trajectory.kind,
            np.array(cfg.robot.start_pose_rad),
            np.array(cfg.trajectory.amplitude_rad_s),
            np.array(cfg.trajectory.period_s),
            cfg.timing.duration_s,
        )
        cycles = round(cfg.timing.duration_s / self.period_s)
        return ReferenceRows(traj, self.period_s, cycles), cycles

    def _run_trajectory(self, refs: ReferenceRows, cycles: int) -> None:
        cfg = self.cfg
        self.phase = "run"
        self.event("info", f"trajectory '{cfg.trajectory.kind}' for {cfg.timing.duration_s:g} s")
        start = time.perf_counter()
        try:
            self._follow(refs, cycles)
        finally:
            self.result.run_wall_s = time.perf_counter() - start

    def run(self) -> SessionResult:
        """Run every phase; never raises an :class:`ExoHilError` (see the result)."""
        # everything allocated so far (libraries, the plant, the codec) lives for the
        # whole session: out of the collector's sight, so that no full collection of
        # it lands inside a 1 ms cycle. Before any drive is enabled: a collection
        # takes longer than a realtime drive's command watchdog.
        therapy = self._therapy()
        # a process that froze its own long-lived state (freeze_long_lived: a sweep's
        # session server) keeps it frozen: the collection then walks only what this
        # session made, and this session's objects stay collectable after it
        mine = not _process_froze
        gc.collect()
        if mine:
            gc.freeze()
        start = time.perf_counter()
        try:
            # the run's rows, before the clock starts and any drive is enabled (locked
            # memory is populated as it is allocated); a failure here is a clean stop
            self.log.reserve(therapy[1])
            self.clock.start()
            self._startup()
            self._move_to_start()
            # the trajectory's first cycle starts now: the cycle count goes on from the
            # start-up and the move (a restart at cycle 0 would stall the drives for as
            # many periods as those took: their watchdog trips)
            self.clock.start(self.cycle)
            self._run_trajectory(*therapy)
            self._ramp_down()
            self.event("info", "session completed")
        except KeyboardInterrupt:
            self._fail(SessionInterrupted("interrupted (Ctrl-C): safe stop"))
        except ExoHilError as err:
            self._fail(err)
        except (can.CanError, OSError) as err:  # the adapter or the virtual bus's broker is gone
            self._bus_lost = True
            self._fail(
                BusLostError(
                    f"the bus failed (interface {self.cfg.bus.interface!r}, channel "
                    f"{self.cfg.bus.channel!r}): {' '.join(str(err).split())}"
                )
            )
        except Exception as err:  # a bug anywhere in the loop must still stop the drives
            log.debug("internal error in the %s phase", self.phase, exc_info=True)
            self._fail(
                SessionError(
                    f"internal error in the {self.phase} phase: {type(err).__name__}: {err}"
                )
            )
        except BaseException as err:  # SystemExit, a cancellation: stop the drives, then go
            self._fail(SessionError(f"{type(err).__name__} in the {self.phase} phase"))
            raise
        finally:
            if mine:
                gc.unfreeze()
            self.result.wall_s = time.perf_counter() - start
        self._summarise()
        self._read_drive_counters()
        return self.result
