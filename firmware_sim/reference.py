"""The joint-drive firmware, one joint at a time: the pure scalar reference (CiA 402 style).

No bus, no clock, no physics: it is fed decoded messages, reject events and the true
joint position, each with the drive's time ``now_s`` (injected), and it puts the
messages it wants to send into :attr:`ReferenceDrive.outbox`. Its settings side (the
settings as plain slots, the status window, the digest, parameter reads and writes)
is :class:`~firmware_sim.parameters.DriveParameters`; this module is the state
machine, the torque law, the fault latch and the per-SYNC cycle.

States (:class:`~exo_hil.can.messages.DriveState`)::

    DISABLED --READY--> READY --ENABLE--> ENABLED --QUICK_STOP--> QUICK_STOP
       ^  <----DISABLE---'  <---READY-----'  |  <--ENABLE (torque at 0)--'
       '--------------------DISABLE----------'
    any --fault--> FAULT --FAULT_RESET (cause gone)--> DISABLED

The torque in effect for the coming physics interval, ``u``, is computed by
:meth:`ReferenceDrive._compute` from the torque of the previous interval (``u_base``)
and the target, with :func:`~firmware_sim.limits.clamp_torque`: ENABLED with a command:
the commanded torque, clamped to ``±torque_limit`` and then to ``u_base ± rate_limit·T``;
otherwise 0, reached at once (``stop_mode`` STO: DISABLED, READY and FAULT) or at the
rate limit (SS1, and always in QUICK_STOP). :meth:`commit` hands ``u`` (quantized,
minus the gearbox friction) to the plant and counts the clamps; :meth:`end_interval`
makes it the new ``u_base``. The fault causes are the checks of
:mod:`firmware_sim.limits`, shared by every path.

Per SYNC: :meth:`~ReferenceDrive.sample` (encoder, then :meth:`check`),
:meth:`~ReferenceDrive.latch` and :meth:`~ReferenceDrive.status`, or the three in one
:meth:`on_sync`. The per-cycle code reads the settings it needs from plain slots,
refreshed whenever :attr:`settings` or :attr:`window` is assigned.
"""

from __future__ import annotations

import math
import random
from collections.abc import Callable

from exo_hil.can.constructors import compile_constructor
from exo_hil.can.messages import (
    ControlWord,
    DriveState,
    DriveStatus,
    Emergency,
    FaultBits,
    Heartbeat,
    Message,
    TorqueSetpoint,
)
from firmware_sim import limits
from firmware_sim.defects import Defect
from firmware_sim.parameters import EPS_S, DriveParameters
from firmware_sim.settings import (
    DriveCounters,
    DriveSettings,
    StatusWindow,
)

DISABLED, READY, ENABLED, QUICK_STOP, FAULT = (int(s) for s in DriveState)
STATES = tuple(DriveState)
_tanh = math.tanh
_CW_DISABLE, _CW_READY, _CW_ENABLE, _CW_QUICK_STOP, _CW_FAULT_RESET = (
    int(c)
    for c in (
        ControlWord.DISABLE,
        ControlWord.READY,
        ControlWord.ENABLE,
        ControlWord.QUICK_STOP,
        ControlWord.FAULT_RESET,
    )
)
#: ``DriveStatus(...)`` without the frozen dataclass's per-field ``__setattr__``
new_status = compile_constructor(DriveStatus)


class ReferenceDrive(DriveParameters):
    """Firmware of one joint drive (the scalar reference).

    Parameters
    ----------
    node
        CAN node id (1..8).
    settings
        The drive's settings (writable ones change through :meth:`on_param`).
    period_s
        Control period T (the SYNC period), for the slew limit and the encoder.
    counter_modulus
        Alive-counter modulus of the outgoing frames (codec's, FD 256, classic 16).
    defects
        Defect-injection mask (:mod:`firmware_sim.defects`); 0 on a healthy drive.
    seed
        Seed of the encoder noise.
    window
        Range of the status frame's signals (:class:`StatusWindow`).
    """

    __slots__ = (
        "_amp_flag",
        "_base",
        "_cmd_counter",
        "_ctr",
        "_defects",
        "_faults",
        "_fb",
        "_last_estop_s",
        "_last_valid_s",
        "_next_hb_s",
        "_no_amp",
        "_no_estop",
        "_no_latch",
        "_no_slew",
        "_no_watchdog",
        "_pending",
        "_pending_counter",
        "_pos",
        "_rate_flag",
        "_sess_ctr",
        "_state",
        "_state_before_fault",
        "_status_ctr",
        "_target",
        "_target_counter",
        "_u",
        "_vel",
        "applied_torque_nm",
        "clamps_amplitude",
        "clamps_rate",
        "commands",
        "e2e_consecutive",
        "emergencies",
        "node",
        "on_watchdog",
        "outbox",
        "period_s",
        "rejects",
        "resets_refused",
        "rng",
    )

    def __init__(
        self,
        node: int,
        settings: DriveSettings,
        *,
        period_s: float,
        counter_modulus: int = 256,
        defects: int = 0,
        seed: int = 0,
        window: StatusWindow | None = None,
    ) -> None:
        self.node = node
        self.period_s = period_s
        self.window = window or StatusWindow()
        self._defects = int(defects)
        self._no_amp = bool(defects & Defect.TORQUE_CLAMP_OFF)
        self._no_slew = bool(defects & Defect.SLEW_CLAMP_OFF)
        self._no_watchdog = bool(defects & Defect.WATCHDOG_OFF)
        self._no_estop = bool(defects & Defect.ESTOP_IGNORED)
        self._no_latch = bool(defects & Defect.FAULT_LATCH_OFF)
        self.rng = random.Random(seed)
        self.outbox: list[Message] = []
        self.rejects: dict[str, int] = {}
        self.clamps_amplitude = 0
        self.clamps_rate = 0
        self.commands = 0
        self.emergencies = 0
        self.resets_refused = 0
        self.e2e_consecutive = 0
        self.applied_torque_nm = 0.0
        #: told (drive, judged at, last valid command) when the command watchdog trips:
        #: the runtime's account of whose silence it was (None: nobody listens)
        self.on_watchdog: Callable[[ReferenceDrive, float, float], None] | None = None
        # Alive counters: heartbeat, emergency, parameter response, then the modulus;
        # the status frame's (one per cycle) is a slot of its own
        self._ctr = [0, 0, 0, counter_modulus]
        self._status_ctr = 0
        self._state = DISABLED
        self._state_before_fault = DISABLED
        self._faults = 0
        self._fb = FaultBits.NONE
        self._target: float | None = None
        self._target_counter = 0
        self._pending: float | None = None
        self._pending_counter = 0
        self._cmd_counter = 0
        self._u = 0.0
        self._base = 0.0
        self._amp_flag = False
        self._rate_flag = False
        self._last_valid_s = 0.0
        self._last_estop_s = -math.inf
        self._next_hb_s = 0.0
        self._pos = 0.0
        self._vel = 0.0
        self._locked = False
        self._digest = 0
        self._sess_ctr = 0
        self.settings = settings
        self._apply_settings()

    @property
    def state(self) -> DriveState:
        """Current state."""
        return STATES[self._state]

    def next_session_counter(self) -> int:
        """The alive counter of this drive's next SessionResponse."""
        n = self._sess_ctr
        self._sess_ctr = (n + 1) % self._ctr[3]
        return n

    @property
    def faults(self) -> FaultBits:
        """Latched faults."""
        return self._fb

    @property
    def defects(self) -> int:
        """Defect-injection mask (0 on a healthy drive)."""
        return self._defects

    @property
    def torque_nm(self) -> float:
        """The torque setpoint in effect for the coming interval (after clamping)."""
        return self._u

    @property
    def position_rad(self) -> float:
        """Last measured position (encoder, before the status window)."""
        return self._pos

    @property
    def velocity_rad_s(self) -> float:
        """Last estimated velocity."""
        return self._vel

    def boot(self, now_s: float) -> None:
        """Power-on: send the boot-up heartbeat and start the heartbeat schedule."""
        self._last_valid_s = now_s
        self.send_heartbeat()
        self._next_hb_s = now_s + self._hb_period_s

    # -- the torque law ---------------------------------------------------------------
    def _compute(self) -> None:
        st = self._state
        target = self._target
        if st == ENABLED and target is not None:
            u, amp, rate = limits.clamp_torque(
                target,
                self._base,
                self._lim,
                self._step_nm,
                amplitude=not self._no_amp,
                slew=not self._no_slew,
            )
            self._u = u
            self._amp_flag = amp
            self._rate_flag = rate
            return
        if st != QUICK_STOP and self._sto:
            self._u = 0.0  # STO: off at once
            self._amp_flag = self._rate_flag = False
            return
        # SS1 / quick stop: to zero at the rate limit (a slew clamp only counts ENABLED)
        u, _, rate = limits.clamp_torque(
            0.0, self._base, self._lim, self._step_nm, amplitude=False, slew=not self._no_slew
        )
        self._u = u
        self._amp_flag = False
        self._rate_flag = rate and st == ENABLED

    def commit(self, velocity_rad_s: float) -> float:
        """The joint torque for the coming physics interval; counts clamps.

        ``u`` quantized to ``torque_resolution_nm`` (never beyond the amplitude limit)
        minus gearbox friction ``τ_c tanh(dq/ε) + b dq`` at the true velocity.
        """
        if self._amp_flag:
            self.clamps_amplitude += 1
        if self._rate_flag:
            self.clamps_rate += 1
        u = self.applied_torque_nm = self._u
        res = self._res
        if res > 0.0:
            q = round(u / res) * res
            lim = self._lim
            if q > lim and u <= lim:
                q -= res
            elif q < -lim and u >= -lim:
                q += res
            u = q
        c = self._friction_c
        if c > 0.0:
            u -= c * _tanh(velocity_rad_s / self._friction_eps)
        return u - self._friction_b * velocity_rad_s

    def end_interval(self, recompute: bool = True) -> None:
        """The committed torque becomes the base of the next interval's slew limit.

        ``recompute=False`` when :meth:`latch` follows before the next commit anyway
        (lockstep, ``apply_at = "sync"``): events in between recompute on their own.
        """
        self._base = self._u
        if recompute:
            self._compute()

    # -- events ---------------------------------------------------------------------
    def on_command(self, sp: TorqueSetpoint, counter: int, now_s: float) -> None:
        """A valid command slot for this drive (already past CRC/counter/range checks)."""
        self.commands += 1
        self._last_valid_s = now_s
        self.e2e_consecutive = 0
        cw = sp.control
        st = self._state
        if st == ENABLED and cw == _CW_ENABLE:  # the steady state, first
            if self._receipt:
                self._target = sp.torque_nm
                self._target_counter = counter
                self._compute()
            else:
                self._pending = sp.torque_nm
                self._pending_counter = counter
            return
        if st == FAULT:
            if cw == _CW_FAULT_RESET:
                if self._cause_gone(now_s, resetting=True):
                    self._faults = 0
                    self._fb = FaultBits.NONE
                    self._state = DISABLED
                    self._target = self._pending = None
                    self._compute()
                else:
                    self.resets_refused += 1
            return
        if cw == _CW_DISABLE:
            self._set_state(DISABLED)
        elif cw == _CW_READY:
            if st in (DISABLED, ENABLED):
                self._set_state(READY)
        elif cw == _CW_ENABLE:
            if st == READY or (st == QUICK_STOP and self._u == 0.0 and self._base == 0.0):
                self._set_state(ENABLED)
            if self._state == ENABLED:
                if self._receipt:
                    self._target = sp.torque_nm
                    self._target_counter = counter
                    self._compute()
                else:
                    self._pending = sp.torque_nm
                    self._pending_counter = counter
        elif cw == _CW_QUICK_STOP:
            if st == ENABLED:
                self._set_state(QUICK_STOP)
            elif st == READY:
                self._set_state(DISABLED)

    def _set_state(self, st: int) -> None:
        if st != self._state:
            self._state = st
            if st in (READY, ENABLED):
                self._locked = True  # the settings hold until the next session
            if st != ENABLED:
                self._target = self._pending = None
            self._compute()

    def on_reject(self, reason: str, now_s: float) -> None:
        """A frame addressed to this drive failed a check (``reason``: crc, counter, …)."""
        self.rejects[reason] = self.rejects.get(reason, 0) + 1
        self.e2e_consecutive += 1
        burst = self._burst
        if burst and self.e2e_consecutive >= burst:
            self._fault(FaultBits.E2E, now_s)

    def on_estop(self, now_s: float) -> None:
        """EStop frame: safe stop now (ESTOP fault)."""
        if self._no_estop:
            return
        self._last_estop_s = now_s
        self._fault(FaultBits.ESTOP, now_s)

    def _fault(self, bits: int, now_s: float) -> None:
        new = bits & ~self._faults
        if not new:
            return
        self._faults |= bits
        self._fb = FaultBits(self._faults)
        if self._state != FAULT:
            self._state_before_fault = self._state
            self._state = FAULT
            self._target = self._pending = None
            self._compute()
        self.emergencies += 1
        c = self._ctr
        self.outbox.append(Emergency(self.node, self._fb, DriveState.FAULT, int(new), c[1]))
        c[1] = (c[1] + 1) % c[3]

    def _cause_gone(self, now_s: float, *, resetting: bool) -> bool:
        f = self._faults
        if (
            f & FaultBits.WATCHDOG
            and not resetting
            and limits.watchdog_expired(now_s, self._last_valid_s, self._watchdog_s)
        ):
            return False
        if f & FaultBits.ESTOP and not now_s > self._last_estop_s:
            return False
        if f & FaultBits.POSITION_LIMIT and limits.position_fault(
            self._pos, self._pos_min, self._pos_max, self._range_check
        ):
            return False
        if f & FaultBits.OVER_SPEED and limits.speed_fault(self._vel, self._vel_lim):
            return False
        burst = self._burst
        return not (f & FaultBits.E2E and burst and self.e2e_consecutive >= burst)

    def tick(self, now_s: float) -> None:
        """Time passes: command watchdog and heartbeat (call at least every period)."""
        self.meet_watchdog(now_s)
        if now_s >= self._next_hb_s - EPS_S:
            self._heartbeat_due(now_s)
        if self._state == FAULT and self._no_latch:
            self._auto_clear(now_s)

    def meet_watchdog(self, now_s: float) -> None:
        """The command watchdog at ``now_s``: FAULT if ENABLED and no valid command came
        for longer than its timeout (before a command that arrived at ``now_s`` is
        taken, the silence it ends is judged first)."""
        if (
            self._state == ENABLED
            and not self._no_watchdog
            and limits.watchdog_expired(now_s, self._last_valid_s, self._watchdog_s)
        ):
            self._fault(FaultBits.WATCHDOG, now_s)
            if self.on_watchdog is not None:
                self.on_watchdog(self, now_s, self._last_valid_s)

    def _heartbeat_due(self, now_s: float) -> None:
        self.send_heartbeat()
        period = self._hb_period_s
        nxt = self._next_hb_s + period
        self._next_hb_s = nxt if nxt > now_s else now_s + period

    def _auto_clear(self, now_s: float) -> None:
        # Defect fault_latch_off: the fault forgets itself once its cause is gone.
        if self._cause_gone(now_s, resetting=False):
            self._faults = 0
            self._fb = FaultBits.NONE
            self._state = self._state_before_fault
            self._last_valid_s = now_s
            self._compute()

    def send_heartbeat(self) -> None:
        """Queue a Heartbeat (state and defect mask) now."""
        c = self._ctr
        self.outbox.append(
            Heartbeat(self.node, STATES[self._state], self._defects, c[0], self._digest)
        )
        c[0] = (c[0] + 1) % c[3]

    def sample(self, q_true_rad: float, now_s: float, periods: int = 1) -> None:
        """Sample the encoder at ``now_s`` (the SYNC instant, ``periods`` physics
        periods after the previous sample); limit checks; watchdog."""
        self._pos, self._vel = self._encoder.sample(q_true_rad, periods)
        self.check(now_s)

    def check(self, now_s: float) -> None:
        """The checks on a new sample (position, speed), then :meth:`tick`."""
        if limits.position_fault(self._pos, self._pos_min, self._pos_max, self._range_check):
            self._fault(FaultBits.POSITION_LIMIT, now_s)
        if limits.speed_fault(self._vel, self._vel_lim):
            self._fault(FaultBits.OVER_SPEED, now_s)
        self.tick(now_s)

    def latch(self) -> None:
        """SYNC: take the newest command received since the previous SYNC (sync mode)."""
        if self._pending is not None:
            self._target = self._pending
            self._target_counter = self._pending_counter
            self._pending = None
        self._cmd_counter = self._target_counter
        self._compute()

    def status(self) -> DriveStatus:
        """The status frame of this SYNC (position/velocity sampled, torque in effect).

        ``sync``: the torque just latched, in effect until the next SYNC. ``receipt``: a
        command may still change the coming interval's torque after this frame, so it
        reports what was applied over the interval that just ended (the truth the
        master's estimator needs, and a sequence whose steps are the real slew).
        """
        n = self._status_ctr
        self._status_ctr = (n + 1) % self._ctr[3]
        return new_status(
            self.node,
            limits.roll_over(self._pos, self._w_lo, self._w_hi, self._w_span),
            limits.saturate(self._vel, self._w_vm),
            limits.saturate(self._base if self._receipt else self._u, self._w_tm),
            STATES[self._state],
            self._fb,
            self._cmd_counter,
            n,
            self._digest,
        )

    def on_sync(self, q_true_rad: float, now_s: float, periods: int = 1) -> DriveStatus:
        """SYNC in one call: :meth:`sample`, :meth:`latch`, then :meth:`status`.

        Messages queued on the way (heartbeat, emergency) are in :attr:`outbox`.
        """
        self.sample(q_true_rad, now_s, periods)
        self.latch()
        return self.status()

    def counters(self) -> DriveCounters:
        """A snapshot of the counters."""
        return DriveCounters(
            node=self.node,
            state=self.state,
            faults=self.faults,
            applied_torque_nm=self.applied_torque_nm,
            torque_nm=self._u,
            clamps_amplitude=self.clamps_amplitude,
            clamps_rate=self.clamps_rate,
            rejects=dict(self.rejects),
            e2e_consecutive=self.e2e_consecutive,
            commands=self.commands,
            emergencies=self.emergencies,
            resets_refused=self.resets_refused,
            defects=self._defects,
        )
