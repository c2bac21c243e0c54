"""A drive's settings as the firmware holds them, and its parameter service on the bus.

:class:`DriveParameters` is the settings side of one joint drive
(:class:`~firmware_sim.reference.ReferenceDrive` builds on it): the settings copied
into plain slots for the per-cycle code whenever they are assigned, the status
frame's window, the settings digest the master reads back, and the answer to a
parameter request (writes only when DISABLED with the torque off, within the range
of :data:`~firmware_sim.settings.PARAMS`, and not once the drive has been READY or
ENABLED in the current session).
"""

from __future__ import annotations

import math
import random
from dataclasses import replace
from typing import Any

from exo_hil.can.messages import DriveState, Param, ParamRequest, ParamResponse, ParamStatus
from exo_hil.can.secoc import DIGEST_PARAMS, settings_digest
from firmware_sim.encoder import Encoder
from firmware_sim.settings import (
    COUNTER_MAX,
    PARAMS,
    READ_ONLY,
    STO,
    DriveSettings,
    StatusWindow,
)

__all__ = ["EPS_S", "DriveParameters"]

EPS_S = 1e-9  # time comparisons on a float clock
_DISABLED = int(DriveState.DISABLED)


class DriveParameters:
    """The settings, status window and parameter service of one drive (a base class).

    The subclass sets ``node``, ``period_s``, ``rng`` and the state below before it
    first assigns :attr:`settings`.
    """

    __slots__ = (
        "_burst",
        "_digest",
        "_encoder",
        "_friction_b",
        "_friction_c",
        "_friction_eps",
        "_hb_period_s",
        "_lim",
        "_locked",
        "_pos_max",
        "_pos_min",
        "_range_check",
        "_receipt",
        "_res",
        "_settings",
        "_step_nm",
        "_sto",
        "_vel_lim",
        "_w_hi",
        "_w_lo",
        "_w_span",
        "_w_tm",
        "_w_vm",
        "_watchdog_s",
        "_window",
    )

    # the drive's own state that the parameter service reads (the subclass's slots)
    node: int
    period_s: float
    rng: random.Random
    rejects: dict[str, int]
    clamps_amplitude: int
    clamps_rate: int
    _defects: int
    _state: int
    _u: float
    _base: float
    _ctr: list[int]

    @property
    def settings(self) -> DriveSettings:
        """The drive's settings (assigning them takes effect at once, the encoder is
        rebuilt only by a parameter write)."""
        return self._settings

    @settings.setter
    def settings(self, s: DriveSettings) -> None:
        self._settings = s
        # the scalars the per-cycle code reads, as plain slots
        self._step_nm = s.rate_limit_nm_s * self.period_s
        self._receipt = s.apply_at == "receipt"
        self._lim = s.torque_limit_nm
        self._sto = s.stop_mode == STO
        self._watchdog_s = s.watchdog_timeout_s + EPS_S
        self._hb_period_s = s.heartbeat_period_s
        self._range_check = s.range_check
        self._pos_min = s.position_min_rad
        self._pos_max = s.position_max_rad
        self._vel_lim = s.velocity_limit_rad_s
        self._res = s.torque_resolution_nm
        self._friction_c = s.friction_coulomb_nm
        self._friction_eps = s.friction_smoothing_rad_s
        self._friction_b = s.friction_viscous_nm_s
        self._burst = s.e2e_error_burst
        if hasattr(self, "_defects"):
            self._digest = settings_digest([self.read_param(p) for p in DIGEST_PARAMS])

    @property
    def window(self) -> StatusWindow:
        """Range of the status frame's signals."""
        return self._window

    @window.setter
    def window(self, w: StatusWindow) -> None:
        self._window = w
        self._w_lo = w.position_lo_rad
        self._w_hi = w.position_hi_rad
        self._w_span = w.position_hi_rad - w.position_lo_rad
        self._w_vm = w.velocity_max_rad_s
        self._w_tm = w.torque_max_nm

    def _apply_settings(self) -> None:
        s = self._settings
        self._encoder = Encoder(
            s.encoder_cpr,
            self.period_s,
            filter_hz=s.velocity_filter_hz,
            noise_counts=s.encoder_noise_counts,
            latency_samples=s.encoder_latency_samples,
            rng=self.rng,
        )

    @property
    def settings_digest(self) -> int:
        """CRC-16 of the settings the master reads back (in every status / heartbeat)."""
        return self._digest

    @property
    def locked(self) -> bool:
        """Parameter writes refused: the drive has been READY or ENABLED in this session."""
        return self._locked

    def new_session(self) -> None:
        """A master started a new (authenticated) session with this drive: it may
        configure the drive again until it first readies or enables it."""
        self._locked = False

    def read_param(self, param: Param) -> float:
        """Current value of ``param``."""
        if param == Param.DEFECTS:
            return float(self._defects)
        if param == Param.CLAMP_COUNT:
            return float(min(self.clamps_amplitude + self.clamps_rate, COUNTER_MAX))
        if param == Param.REJECT_COUNT:
            return float(min(sum(self.rejects.values()), COUNTER_MAX))
        spec = PARAMS.get(param)
        if spec is None:
            raise KeyError(param)
        return float(getattr(self.settings, spec[0]))

    def on_param(self, req: ParamRequest) -> ParamResponse:
        """Answer a parameter request (writes only when DISABLED, range-checked, and
        not once the drive has been READY or ENABLED in the current session)."""
        c = self._ctr
        ctr = c[2]
        c[2] = (c[2] + 1) % c[3]
        param = req.param
        try:
            value = self.read_param(param)
        except KeyError:
            return ParamResponse(self.node, param, ParamStatus.UNKNOWN_PARAM, 0.0, ctr)
        if not req.write:
            return ParamResponse(self.node, param, ParamStatus.OK, value, ctr)
        if param in READ_ONLY or self._locked or self._state != _DISABLED or self._u or self._base:
            # Writes only once DISABLED and the torque is off (an SS1 ramp has ended),
            # and never after the session's first enable: the settings the master
            # checked hold for the whole session.
            return ParamResponse(self.node, param, ParamStatus.READ_ONLY, value, ctr)
        name, lo, hi, lo_open, integer = PARAMS[param]
        v = req.value
        ok = math.isfinite(v) and (lo < v if lo_open else lo <= v) and v <= hi
        if integer:
            ok = ok and v == int(v)
        s = self.settings
        if ok and param == Param.POSITION_MIN_RAD:
            ok = v < s.position_max_rad
        if ok and param == Param.POSITION_MAX_RAD:
            ok = v > s.position_min_rad
        if not ok:
            return ParamResponse(self.node, param, ParamStatus.OUT_OF_RANGE, value, ctr)
        new_value: Any = int(v) if integer else float(v)
        self.settings = replace(s, **{name: new_value})
        self._apply_settings()
        return ParamResponse(self.node, param, ParamStatus.OK, self.read_param(param), ctr)
