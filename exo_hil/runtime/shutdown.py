"""A session's end: the ramp-down and disable of a completed run, the safe stop of
a failed one (quick stop, then the e-stop), the drives' counters read back, and the
summary of the result."""

from __future__ import annotations

import math

import can
import numpy as np

from exo_hil.can.messages import ControlWord, DriveState, FaultBits, Param, StopReason
from exo_hil.can.vbus.spin import duty_guard
from exo_hil.errors import DriveFaultError, ExoHilError, StatusTimeoutError
from exo_hil.log import timing
from exo_hil.metrics import chatter, rms_error
from exo_hil.runtime.session_cycle import SessionCycle


class Shutdown(SessionCycle):
    """The ``rampdown`` and ``stop`` phases of a session, and its summary."""

    def _ramp_down(self) -> None:
        self.phase = "rampdown"
        u = self._u_prev.copy()
        rate = np.minimum(-self._du_min, self._du_max)
        steps = max(
            math.ceil(float(np.max(np.abs(u) / rate))) if np.any(u) else 0,
            round(self.cfg.session.ramp_down_s / self.period_s),
        )
        for k in range(1, steps + 1):
            target = u * (1.0 - k / steps)
            self._sync_and_read()
            self._require_enabled()
            cmd = np.clip(target, self._u_prev + self._du_min, self._u_prev + self._du_max)
            self.master.send_torques(cmd.tolist(), ControlWord.ENABLE)
            self._u_prev = cmd
        self._disable(ControlWord.DISABLE, DriveState.DISABLED)
        self.event("info", "torque ramped down; drives disabled")

    def _disable(self, word: ControlWord, want: DriveState, cycles: int = 50) -> bool:
        for _ in range(cycles):
            self.master.send_torques([0.0] * self.n, word)
            self._sync_and_read()
            if all(s in (want, DriveState.DISABLED, DriveState.FAULT) for s in self._states):
                return True
        return False

    def safe_stop(self, reason: str) -> None:
        """Bring every drive to a safe stop: quick stop, then e-stop if unconfirmed."""
        self.phase = "stop"
        self.event("error", f"safe stop: {reason}")
        confirmed = False
        try:
            rate = float(np.min(np.minimum(-self._du_min, self._du_max)))
            cycles = math.ceil(float(np.max(np.abs(self._u_prev))) / rate) + 20
            for _ in range(cycles):
                # the drives ramp down on their own; the commanded torque ramps too, so
                # that no frame on the bus ever asks for a step beyond the rate limit
                u = np.clip(0.0, self._u_prev + self._du_min, self._u_prev + self._du_max)
                self.master.send_torques(u.tolist(), ControlWord.QUICK_STOP)
                self._u_prev = u
                self._sync_and_read()
                if all(
                    s in (DriveState.QUICK_STOP, DriveState.FAULT, DriveState.DISABLED)
                    for s in self._states
                ) and not np.any(self._last_applied):
                    confirmed = True
                    break
        except Exception as err:  # a bus error too: the e-stop below is still tried
            self.event("error", f"drives did not confirm the quick stop: {err}")
        if not confirmed:
            try:
                self.master.send_estop(StopReason.CONTROLLER_FAULT)
                self.event("error", "e-stop broadcast sent")
            except Exception as err:  # the bus itself may be gone: nothing more to send
                self.event("fatal", f"could not send the e-stop: {err}")
        else:
            self.event("warning", "every drive confirmed the quick stop at zero torque")

    def _fail(self, err: ExoHilError) -> None:
        self.result.exit_code = err.exit_code if err.exit_code != 0 else 1
        self.result.reason = str(err) + self._stall_hint(err)
        if isinstance(err, StatusTimeoutError) or self.phase != "startup" or self.cycle > 0:
            self.safe_stop(str(err))
        else:
            # the caller reports the reason itself: once on the console is enough
            self.event("error", f"session did not start: {err}", echo=False)

    def _stall_hint(self, err: ExoHilError) -> str:
        """For a drive watchdog after the master's own overruns: the likely cause."""
        stats = self.clock.stats
        watchdog = any(FaultBits.WATCHDOG in f for f in self._faults)
        if not (isinstance(err, DriveFaultError) and watchdog and stats.overruns):
            return ""
        longest, parts, cpu_s = self.longest
        where = ""
        if longest > 0.0:
            most = max(range(len(parts)), key=parts.__getitem__)
            where = (
                f", its longest cycle {longest * 1e3:.1f} ms, {parts[most] * 1e3:.1f} ms of "
                f"it {timing.PART_PHRASES[timing.PARTS[most]]}"
            )
            if cpu_s > 0.0:
                where += f", {cpu_s * 1e3:.1f} ms of it on the processor"
        return (
            f" (the master had lost {self.clock.skipped} periods to {stats.overruns} "
            f"overruns{where}: this host did not keep the {self.period_s * 1e3:g} ms period; "
            "try a quieter machine, a longer timing.period_s or --clock lockstep)"
        )

    def _read_drive_counters(self) -> None:
        """Read back every drive's clamp and reject counters (when it still answers)."""
        if self.result.run_cycles == 0 or self._bus_lost:
            return
        timeout = self.cfg.session.param_timeout_s
        clamps: list[int] = []
        rejects: list[int] = []
        try:
            for node in self.cfg.robot.node_ids:
                clamps.append(int(self.master.read_param(node, Param.CLAMP_COUNT, timeout)))
                rejects.append(int(self.master.read_param(node, Param.REJECT_COUNT, timeout)))
        except (ExoHilError, can.CanError) as err:
            self.event("warning", f"drive counters not read back: {err}")
            return
        self.result.drive_clamps = clamps
        self.result.drive_rejects = rejects
        self._record_drive_states()
        self.recorder.drives(
            self.now_ns(),
            self.cycle,
            [],
            self.master.counters.rejected_total,
            clamped=self.result.clamps_observed,
            drive_clamps=clamps,
            drive_rejects=rejects,
        )

    def _summarise(self) -> None:
        res, lg = self.result, self.log
        res.cycles = self.cycle
        res.sim_s = self.cycle * self.period_s
        res.period_s, res.clock = self.period_s, self.cfg.timing.clock
        res.overruns = self.clock.stats.overruns
        res.jitter_p50_s = self.clock.stats.percentile(50)
        res.jitter_p99_s = self.clock.stats.percentile(99)
        if self.work_s:
            res.work_p50_s, res.work_p99_s = (
                float(v) for v in np.percentile(self.work_s, [50.0, 99.0])
            )
        if self.on_cpu:
            cycle_s, cpu_s = np.array(self.on_cpu).T
            res.cpu_share, res.cpu_share_peak = timing.processor_share(cycle_s, cpu_s)
        guard = duty_guard()
        res.duty_limit = guard.limit if guard is not None else 0.0
        res.rejected_frames = dict(self.master.counters.rejected)
        res.frames_sent = self.master.counters.frames_sent
        res.frames_received = self.master.counters.frames_received
        res.drive_report_violations = list(self.reports.violations)
        res.foreign_frames = self.watch.foreign_frames if self.watch is not None else 0
        res.u_limit = list(self.limits.u_bound)
        res.du_limit = list(self.limits.du_bound)
        if len(lg):
            dq, dq_ref = lg.dq, lg.dq_ref
            q, q_ref = lg.q, lg.q_ref
            res.rms_velocity_error = rms_error(dq_ref, dq)
            res.rms_position_error = rms_error(q_ref, q)
            u = lg.u_cmd
            res.max_abs_u = np.max(np.abs(u), axis=0).tolist()
            du = np.diff(u, axis=0) if len(u) > 1 else np.zeros((1, self.n))
            res.max_abs_du = np.max(np.abs(du), axis=0).tolist()
            ch = chatter(u, res.du_limit)
            res.du_at_limit_share, res.du_sign_flip_share = ch.at_rate_limit, ch.sign_flips
            applied = lg.u_applied
            res.clamps_observed = (
                np.sum(np.abs(applied[1:] - u[:-1]) > 1.5e-3, axis=0).tolist()
                if len(u) > 1
                else [0] * self.n
            )
            tol = 1e-9
            res.limit_violations = int(
                np.sum(np.abs(u) > np.array(res.u_limit) + tol)
                + np.sum(np.abs(du) > np.array(res.du_limit) + tol)
            )
        # what the drives themselves reported counts too, whatever was commanded
        res.limit_violations += len(res.drive_report_violations)
