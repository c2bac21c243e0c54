"""A session's bring-up: the listen for another master, the wait for the drives,
the read-back of their settings against the configuration, and their enable."""

from __future__ import annotations

import math
import time
from typing import Any, cast

from exo_hil.can.messages import ControlWord, DriveState
from exo_hil.can.secoc import DIGEST_PARAMS, settings_digest
from exo_hil.errors import DriveFaultError, DriveSettingsError
from exo_hil.runtime.monitor import LISTEN_S
from exo_hil.runtime.session_cycle import SessionCycle

#: the drives' STOP_MODE parameter for each ``drives.stop_mode``
STOP_MODES = {"sto": 0, "ss1": 1}

#: parameters read back from every drive before the session starts
READBACK = DIGEST_PARAMS  #: the settings digest covers exactly what is read back

#: float32 on the wire: allow its rounding when comparing limits
_F32_TOL = 1e-5


class BringUp(SessionCycle):
    """The ``startup`` phase of a session."""

    def _say_skipped_checks(self) -> None:
        """Once per session: each check of :data:`MASTER_CHECKS` not applied, and why."""
        for name, why in self.skipped_checks.items():
            self.event("warning", f"{name} not applied on these drives: {why}")

    def _listen_for_masters(self) -> None:
        """Before start-up, listen (without sending) for another drive master: a second
        SYNC producer is refused before any drive is enabled. Not on a private
        in-process bus (``service``), which nobody else can reach, nor without the bus
        watch (a profile whose master does not know the other senders' frames)."""
        master: Any = self.master
        if self.watch is None or master.service is not None:
            return
        deadline = time.monotonic() + LISTEN_S
        while (left := deadline - time.monotonic()) > 0:
            master.poll(min(left, 0.01))
        master.poll(0.0)  # what came in the window and is still unread (held up)
        self._refuse_other_senders()

    def _refuse_other_senders(self) -> None:
        err = self.watch.error(before_start=True) if self.watch is not None else None
        if err is not None:
            raise err

    def _startup(self) -> None:
        cfg = self.cfg
        self._say_skipped_checks()
        self._listen_for_masters()
        self.event("info", f"waiting for drives {list(cfg.robot.node_ids)}")
        self.master.wait_for_drives(cfg.session.heartbeat_timeout_s, max(self.period_s, 0.01))
        self._verify_settings()
        self._refuse_other_senders()
        # the first cycle on the clock starts now: the wait for the drives above was no
        # cycle of the master's, and it is not an overrun (it once counted as one, with
        # the 100-odd periods the bring-up took, in every realtime session)
        self.clock.start(self.cycle)
        for target in (ControlWord.READY, ControlWord.ENABLE):
            want = DriveState.READY if target is ControlWord.READY else DriveState.ENABLED
            for _ in range(100):
                self.master.send_torques([0.0] * self.n, target)
                self._sync_and_read()
                if all(s is want for s in self._states):
                    break
                if any(s is DriveState.FAULT for s in self._states):
                    self._require_enabled()
            else:
                raise DriveFaultError(f"drives did not reach {want.name}: {self._states}")
        self._u_prev = self._last_applied.copy()
        self._echo_on = True
        self.event("info", "drives enabled")

    def _verify_settings(self) -> None:
        cfg = self.cfg
        for i, node in enumerate(cfg.robot.node_ids):
            timeout = cfg.session.param_timeout_s
            # a profile whose drives cannot report a setting (moteus: no slew limit, no
            # window) lists what they can; the others are said to be unverified
            readable = getattr(self.master, "readback", frozenset(READBACK))
            values = {
                p.name: self.master.read_param(node, p, timeout) if p in readable else math.nan
                for p in READBACK
            }
            if i == 0 and len(readable) < len(READBACK):
                names = ", ".join(p.name for p in READBACK if p not in readable)
                self.event("warning", f"drive settings the drives cannot report: {names}")
            self.result.drive_settings[node] = values
            joint = cfg.robot.joints[i]
            limit = max(abs(cfg.limits.torque_min_nm[i]), cfg.limits.torque_max_nm[i])
            rate = max(abs(cfg.limits.rate_min_nm_s[i]), cfg.limits.rate_max_nm_s[i])
            drv = cfg.drives
            # (what, read back, most the config allows, unit): a drive set looser than
            # its configuration (a longer watchdog, a wider window, a higher speed
            # limit, a slower heartbeat) would hide a failure the session relies on
            checks = (
                ("torque limit", values["TORQUE_LIMIT_NM"], limit, "N·m"),
                ("rate limit", values["RATE_LIMIT_NM_S"], rate, "N·m/s"),
                ("watchdog timeout", values["WATCHDOG_TIMEOUT_S"], drv.watchdog_timeout_s, "s"),
                ("over-speed limit", values["VELOCITY_LIMIT_RAD_S"], drv.velocity_limit_rad_s[i],
                 "rad/s"),
                ("heartbeat period", values["HEARTBEAT_PERIOD_S"], drv.heartbeat_period_s, "s"),
                ("position window's upper end", values["POSITION_MAX_RAD"],
                 drv.position_max_rad[i], "rad"),
                ("position window's lower end", -values["POSITION_MIN_RAD"],
                 -drv.position_min_rad[i], "rad (negated)"),
            )  # fmt: skip
            for what, got, allowed, unit in checks:
                if math.isnan(got):  # not reported (a NaN read back is refused below)
                    continue
                if got > allowed + abs(allowed) * _F32_TOL:
                    raise DriveSettingsError(
                        f"drive {node} ({joint}) {what} is {got:g} {unit}, looser than the "
                        f"configured {allowed:g} {unit}: refusing to start"
                    )
            reported = [p.name for p in READBACK if p in readable]
            if any(math.isnan(values[name]) for name in reported):
                raise DriveSettingsError(
                    f"drive {node} ({joint}) reports no value (NaN) for "
                    f"{[n for n in reported if math.isnan(values[n])]}: refusing to start"
                )
            want_mode = STOP_MODES[drv.stop_mode]
            if "STOP_MODE" in reported and int(values["STOP_MODE"]) != want_mode:
                got_mode = next((k for k, v in STOP_MODES.items() if v == values["STOP_MODE"]), "?")
                raise DriveSettingsError(
                    f"drive {node} ({joint}) stops by {got_mode.upper()}, the config by "
                    f"{drv.stop_mode.upper()} (drives.stop_mode): refusing to start"
                )
            if values["DEFECTS"] != 0:
                raise DriveSettingsError(
                    f"drive {node} ({joint}) reports defect-injection mask "
                    f"{int(values['DEFECTS']):#x}: a drive broken on purpose; refusing to start"
                )
        if "settings digests" in self.skipped_checks:
            return
        # from now on every status (heartbeat on classic CAN) must carry these settings
        cast(Any, self.master).heartbeats.clear()
        self._digests = [
            settings_digest([self.result.drive_settings[n][p.name] for p in DIGEST_PARAMS])
            for n in cfg.robot.node_ids
        ]
