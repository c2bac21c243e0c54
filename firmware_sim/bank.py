"""The drives of one exoskeleton as a bank: their cycle state in two arrays, stepped at once.

A :class:`DriveBank` keeps the n drives' per-cycle state (state, target, torque, slew
base, encoder, watchdog and heartbeat times, limits, counters) in one float and one
integer array of shape (fields, n), and steps what every drive does every cycle --
the SYNC (encoder, fault checks, latch, clamp, status values), the commit (clamp
counts, quantization, friction) and the end of the interval -- for all drives in one
call of one compiled kernel, :func:`_step`.

Each drive stays an object with its own behaviour: :class:`Drive` is a view of one
column of the bank that runs the event code of the scalar reference
(:class:`~firmware_sim.reference.ReferenceDrive`: commands, state machine, faults,
defects, parameters, E2E counters) unchanged, on the bank's arrays. A SYNC on which a
drive has something rare to do (a fault cause, a heartbeat due, a watchdog trip, a
self-clearing fault) leaves that drive to the same reference code; an encoder with
noise is sampled by its :class:`~firmware_sim.encoder.Encoder` (its random draws stay
Python's), one without by the kernel, delay line included.
``tests/firmware/test_bank.py`` holds the bank equal to n reference drives bit for
bit, compiled and as plain Python.

Why compiled: written with numpy, the same bank cost 2-2.6x the n scalar drives at
n = 5..8, numpy's fixed cost per call (``tools/bench_drives.py``). The kernel is
compiled by numba (a wheel, nothing is compiled at install time) on first use, or
loaded from numba's on-disk cache (:func:`kernel`), when a bank is built: before any
drive can be enabled.
"""

from __future__ import annotations

import math
import operator
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np
import numpy.typing as npt

from exo_hil.can.messages import ControlWord, Message, TorqueSetpoint
from exo_hil.errors import FirmwareError
from firmware_sim.encoder import Encoder
from firmware_sim.limits import ROUND_OFF_NM
from firmware_sim.parameters import EPS_S
from firmware_sim.reference import ENABLED, FAULT, QUICK_STOP, STATES, ReferenceDrive
from firmware_sim.reference import new_status as _new_status
from firmware_sim.settings import DriveSettings, StatusWindow

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]

__all__ = ["Drive", "DriveBank", "ReferenceBank", "kernel", "make_bank"]

# -- the rows of the two arrays ---------------------------------------------------------
#: float rows: the drive's attribute in the reference -> row (None: the bank's own)
_FLOAT_ROWS: tuple[tuple[str | None, str], ...] = (
    ("_u", "U"),
    ("_base", "BASE"),
    ("_target", "TARGET"),
    ("_pending", "PENDING"),
    ("_last_valid_s", "LAST_VALID"),
    ("_next_hb_s", "NEXT_HB"),
    ("_pos", "POS"),
    ("_vel", "VEL"),
    ("applied_torque_nm", "APPLIED"),
    ("_lim", "LIM"),
    ("_step_nm", "STEP"),
    ("_watchdog_s", "WATCHDOG"),
    ("_pos_min", "POS_MIN"),
    ("_pos_max", "POS_MAX"),
    ("_vel_lim", "VEL_LIM"),
    ("_res", "RES"),
    ("_friction_c", "FRICTION_C"),
    ("_friction_eps", "FRICTION_EPS"),
    ("_friction_b", "FRICTION_B"),
    ("_w_lo", "W_LO"),
    ("_w_hi", "W_HI"),
    ("_w_span", "W_SPAN"),
    ("_w_vm", "W_VM"),
    ("_w_tm", "W_TM"),
    (None, "ENC_SCALE"),
    (None, "ENC_TO_RAD"),
    (None, "ENC_ALPHA"),
    (None, "ENC_PREV"),
    (None, "ENC_V"),
    # what a step hands back: the status values (three rows in a row), the joint torque
    (None, "OUT_POS"),
    (None, "OUT_VEL"),
    (None, "OUT_TORQUE"),
    (None, "JOINT"),
)
#: integer rows (flags are 0/1)
_INT_ROWS: tuple[tuple[str | None, str], ...] = (
    ("_state", "STATE"),
    ("_cmd_counter", "CMD_CTR"),
    (None, "SENT_CTR"),  # the status counter the step's status frame carries
    ("_target_counter", "TARGET_CTR"),
    ("_pending_counter", "PENDING_CTR"),
    ("_status_ctr", "STATUS_CTR"),
    ("clamps_amplitude", "CLAMPS_AMP"),
    ("clamps_rate", "CLAMPS_RATE"),
    (None, "HAS_TARGET"),
    (None, "HAS_PENDING"),
    ("_amp_flag", "AMP_FLAG"),
    ("_rate_flag", "RATE_FLAG"),
    ("_sto", "STO"),
    ("_receipt", "RECEIPT"),
    ("_range_check", "RANGE_CHECK"),
    ("_no_amp", "NO_AMP"),
    ("_no_slew", "NO_SLEW"),
    ("_no_watchdog", "NO_WATCHDOG"),
    ("_no_latch", "NO_LATCH"),
    (None, "ENC_KERNEL"),  # the kernel steps this encoder (no noise)
    (None, "ENC_HAS_PREV"),
    (None, "MODULUS"),
    # the encoder's delay line, a ring of latency + 1 samples (1: no latency)
    (None, "ENC_SPAN"),
    (None, "ENC_START"),
    (None, "ENC_COUNT"),
)
_F = {name: row for row, (_, name) in enumerate(_FLOAT_ROWS)}
_I = {name: row for row, (_, name) in enumerate(_INT_ROWS)}
#: the flags among the integer rows (a view reads them as bool)
_FLAGS = frozenset(
    {"_amp_flag", "_rate_flag", "_sto", "_receipt", "_range_check"}
    | {"_no_amp", "_no_slew", "_no_watchdog", "_no_latch"}
)
#: the integer fields only Python writes, read from a slot of the drive (the mirror)
_MIRRORED = {"_state": "_m_state", "_receipt": "_m_receipt"}
#: the attributes that are None or a float: the value row, its "has" row
_OPTIONAL = {"_target": ("TARGET", "HAS_TARGET"), "_pending": ("PENDING", "HAS_PENDING")}

# the rows as module constants: numba reads them as compile-time constants
U, BASE, TARGET, PENDING, LAST_VALID, NEXT_HB, POS, VEL, APPLIED = range(9)
LIM, STEP, WATCHDOG, POS_MIN, POS_MAX, VEL_LIM, RES = range(9, 16)
FRICTION_C, FRICTION_EPS, FRICTION_B, W_LO, W_HI, W_SPAN, W_VM, W_TM = range(16, 24)
ENC_SCALE, ENC_TO_RAD, ENC_ALPHA, ENC_PREV, ENC_V = range(24, 29)
OUT_POS, OUT_VEL, OUT_TORQUE, JOINT = range(29, 33)
STATE, CMD_CTR, SENT_CTR, TARGET_CTR, PENDING_CTR, STATUS_CTR = range(6)
CLAMPS_AMP, CLAMPS_RATE, HAS_TARGET, HAS_PENDING, AMP_FLAG, RATE_FLAG = range(6, 12)
STO_ROW, RECEIPT, RANGE_CHECK, NO_AMP, NO_SLEW, NO_WATCHDOG, NO_LATCH = range(12, 19)
ENC_KERNEL, ENC_HAS_PREV, MODULUS, ENC_SPAN, ENC_START, ENC_COUNT = range(19, 25)
assert len(_FLOAT_ROWS) == JOINT + 1 and _F["JOINT"] == JOINT and _F["ENC_V"] == ENC_V
assert len(_INT_ROWS) == ENC_COUNT + 1 and _I["ENC_COUNT"] == ENC_COUNT
assert _I["STO"] == STO_ROW and _I["MODULUS"] == MODULUS

#: the most drives one bank steps (bits of the kernel's int64 answer)
MAX_DRIVES = 62
#: what one call of :func:`_step` does
OP_SYNC, OP_SAMPLE, OP_COMMIT, OP_END, OP_END_RECOMPUTE = range(5)


def _step(
    f: FloatArray,
    i: IntArray,
    ring_p: FloatArray,
    ring_g: IntArray,
    x: FloatArray,
    now_s: float,
    periods: int,
    period_s: float,
    lo: int,
    hi: int,
    op: int,
) -> int:
    """One part of the cycle for the drives (columns) ``lo..hi-1``, in place.

    - ``OP_SYNC``: sample the noiseless encoders at the true positions ``x``
      (``periods`` periods after the previous sample; ``ring_p``/``ring_g``: each
      one's delay line of positions and the periods before each); then, for each drive with
      nothing rare to do, latch, compute the torque and put the status values in
      ``OUT_POS..OUT_TORQUE`` (the frame's counter in ``SENT_CTR``). Returns the
      drives (a bit per column) that left it after the encoder: a fault cause, a
      heartbeat due, a watchdog trip or a self-clearing fault, for the reference's
      :meth:`~ReferenceDrive.check` and the rest of its SYNC.
    - ``OP_SAMPLE``: the noiseless encoders only.
    - ``OP_COMMIT``: count the clamps; ``JOINT`` = the torque on the joint at the
      true velocities ``x`` (quantized, minus friction).
    - ``OP_END`` / ``OP_END_RECOMPUTE``: the torque becomes the slew base (and is
      computed again for the next interval).

    Each line is the scalar reference's (:mod:`firmware_sim.reference`,
    :mod:`firmware_sim.encoder`, :mod:`firmware_sim.limits`), in its order.
    """
    rare = 0
    for k in range(lo, hi):
        if op == OP_COMMIT:
            if i[AMP_FLAG, k]:
                i[CLAMPS_AMP, k] += 1
            if i[RATE_FLAG, k]:
                i[CLAMPS_RATE, k] += 1
            u = f[U, k]
            f[APPLIED, k] = u
            res = f[RES, k]
            if res > 0.0:
                # round() is an int in Python: + 0.0 turns rint's -0.0 into its 0
                qu = (np.rint(u / res) + 0.0) * res
                lim = f[LIM, k]
                if qu > lim and u <= lim:
                    qu -= res
                elif qu < -lim and u >= -lim:
                    qu += res
                u = qu
            v = x[k]
            c = f[FRICTION_C, k]
            if c > 0.0:
                u -= c * math.tanh(v / f[FRICTION_EPS, k])
            f[JOINT, k] = u - f[FRICTION_B, k] * v
            continue
        if op >= OP_END:  # OP_END or OP_END_RECOMPUTE
            f[BASE, k] = f[U, k]
            if op == OP_END:
                continue
        else:
            # the encoder (Encoder.sample without noise)
            if i[ENC_KERNEL, k]:
                p = (np.floor(x[k] * f[ENC_SCALE, k] + 0.5) + 0.0) * f[ENC_TO_RAD, k]
                # the delay line: the sample reported is the oldest of the last
                # latency + 1, with the periods before it (the deque of Encoder)
                span = i[ENC_SPAN, k]
                first = i[ENC_START, k]
                count = i[ENC_COUNT, k]
                if count < span:
                    ring_p[k, count] = p
                    ring_g[k, count] = periods
                    i[ENC_COUNT, k] = count + 1
                else:
                    ring_p[k, first] = p
                    ring_g[k, first] = periods
                    first = (first + 1) % span
                    i[ENC_START, k] = first
                p = ring_p[k, first]
                gap = ring_g[k, first]
                v = f[ENC_V, k]
                if not i[ENC_HAS_PREV, k]:
                    i[ENC_HAS_PREV, k] = 1
                    f[ENC_PREV, k] = p
                elif gap == 1:
                    v = v + f[ENC_ALPHA, k] * ((p - f[ENC_PREV, k]) / period_s - v)
                    f[ENC_V, k] = v
                    f[ENC_PREV, k] = p
                elif gap > 0:
                    alpha = 1.0 - (1.0 - f[ENC_ALPHA, k]) ** float(gap)
                    v = v + alpha * ((p - f[ENC_PREV, k]) / (gap * period_s) - v)
                    f[ENC_V, k] = v
                    f[ENC_PREV, k] = p
                f[POS, k] = p
                f[VEL, k] = v
            if op == OP_SAMPLE:
                continue
            # the checks of ReferenceDrive.check and tick: anything to do is rare
            pos = f[POS, k]
            st = i[STATE, k]
            if (
                (i[RANGE_CHECK, k] and not f[POS_MIN, k] <= pos <= f[POS_MAX, k])
                or abs(f[VEL, k]) > f[VEL_LIM, k]
                or (
                    st == ENABLED
                    and not i[NO_WATCHDOG, k]
                    and now_s - f[LAST_VALID, k] > f[WATCHDOG, k]
                )
                or now_s >= f[NEXT_HB, k] - EPS_S
                or (st == FAULT and i[NO_LATCH, k])
            ):
                rare |= 1 << k
                continue
            # latch
            if i[HAS_PENDING, k]:
                f[TARGET, k] = f[PENDING, k]
                i[TARGET_CTR, k] = i[PENDING_CTR, k]
                i[HAS_TARGET, k] = 1
                i[HAS_PENDING, k] = 0
            i[CMD_CTR, k] = i[TARGET_CTR, k]
        # the torque law (ReferenceDrive._compute, limits.clamp_torque)
        st = i[STATE, k]
        base = f[BASE, k]
        step = f[STEP, k]
        amp = False
        rate = False
        if st == ENABLED and i[HAS_TARGET, k]:
            u = f[TARGET, k]
            lim = f[LIM, k]
            if not i[NO_AMP, k]:
                if u > lim:
                    u = lim
                    amp = True
                elif u < -lim:
                    u = -lim
                    amp = True
            if not i[NO_SLEW, k]:
                if u > base + step + ROUND_OFF_NM:
                    u = base + step
                    rate = True
                elif u < base - step - ROUND_OFF_NM:
                    u = base - step
                    rate = True
        elif st != QUICK_STOP and i[STO_ROW, k]:
            u = 0.0
        else:
            u = 0.0
            if not i[NO_SLEW, k]:
                if u > base + step + ROUND_OFF_NM:
                    u = base + step
                    rate = st == ENABLED
                elif u < base - step - ROUND_OFF_NM:
                    u = base - step
                    rate = st == ENABLED
        f[U, k] = u
        i[AMP_FLAG, k] = 1 if amp else 0
        i[RATE_FLAG, k] = 1 if rate else 0
        if op != OP_SYNC:
            continue
        # the status values (ReferenceDrive.status)
        n = i[STATUS_CTR, k]
        i[SENT_CTR, k] = n
        i[STATUS_CTR, k] = (n + 1) % i[MODULUS, k]
        pos = f[POS, k]
        w_lo = f[W_LO, k]
        if not w_lo <= pos < f[W_HI, k]:
            pos = w_lo + (pos - w_lo) % f[W_SPAN, k]
        f[OUT_POS, k] = pos
        bound = f[W_VM, k]
        v = f[VEL, k]
        f[OUT_VEL, k] = bound if v > bound else -bound if v < -bound else v
        bound = f[W_TM, k]
        t = base if i[RECEIPT, k] else u
        f[OUT_TORQUE, k] = bound if t > bound else -bound if t < -bound else t
    return rare


_KERNEL: Callable[..., int] | None = None


def kernel(compiled: bool = True) -> Callable[..., int]:
    """:func:`_step`, compiled by numba (or loaded from numba's on-disk cache) on the
    first call in a process; ``compiled=False``: the plain Python function (the tests
    run both)."""
    global _KERNEL
    if not compiled:
        return _step
    if _KERNEL is None:
        import numba

        try:
            jitted = numba.njit(cache=True)(_step)
        except RuntimeError:  # no writable place for numba's cache: compile every time
            jitted = numba.njit(cache=False)(_step)
        # compile (or load the cache) now, while the bank is built: numba does it on
        # the first call, which would otherwise be a SYNC (0.2-3 s, after a realtime
        # process has locked its memory)
        f = np.zeros((len(_FLOAT_ROWS), 1))
        i = np.zeros((len(_INT_ROWS), 1), dtype=np.int64)
        ring_g = np.zeros((1, 1), dtype=np.int64)
        jitted(f, i, np.zeros((1, 1)), ring_g, np.zeros(1), 0.0, 1, 0.001, 0, 1, OP_SYNC)
        _KERNEL = jitted
    return _KERNEL


def _per_drive(
    nodes: Sequence[int],
    settings: Sequence[DriveSettings],
    seeds: Sequence[int] | None,
    windows: Sequence[StatusWindow] | None,
) -> tuple[list[int], list[StatusWindow]]:
    """A bank's per-drive arguments checked, with their defaults (seed 0, no window)."""
    n = len(nodes)
    for what, given in (("settings", settings), ("seeds", seeds), ("windows", windows)):
        if given is not None and len(given) != n:
            raise FirmwareError(f"drive bank: expected {n} {what} (one per node), got {len(given)}")
    return (
        list(seeds) if seeds is not None else [0] * n,
        list(windows) if windows is not None else [StatusWindow()] * n,
    )


class DriveBank:
    """n joint drives stepped as arrays (see the module docstring).

    Parameters
    ----------
    nodes
        CAN node id of each drive (1..8), in the bank's order.
    settings
        Each drive's settings.
    period_s
        Control period T, the same for every drive.
    counter_modulus
        Alive-counter modulus of the outgoing frames.
    defects
        Defect-injection mask of every drive (:mod:`firmware_sim.defects`).
    seeds
        Seed of each drive's encoder noise.
    windows
        Range of each drive's status frame signals.
    compiled
        False: step with the plain Python kernel (for tests; the same results).
    """

    def __init__(
        self,
        nodes: Sequence[int],
        settings: Sequence[DriveSettings],
        *,
        period_s: float,
        counter_modulus: int = 256,
        defects: int = 0,
        seeds: Sequence[int] | None = None,
        windows: Sequence[StatusWindow] | None = None,
        compiled: bool = True,
    ) -> None:
        n = len(nodes)
        if n > MAX_DRIVES:  # the kernel returns its rare drives as the bits of an int64
            raise FirmwareError(f"drive bank: expected at most {MAX_DRIVES} drives, got {n}")
        seeds, windows = _per_drive(nodes, settings, seeds, windows)
        self._allocate(n, period_s, counter_modulus, compiled)
        self.drives: tuple[Drive, ...] = tuple(
            Drive(
                node,
                settings[k],
                period_s=period_s,
                counter_modulus=counter_modulus,
                defects=defects,
                seed=seeds[k],
                window=windows[k],
                bank=(self, k),
            )
            for k, node in enumerate(nodes)
        )

    @classmethod
    def _alone(cls, period_s: float, counter_modulus: int) -> DriveBank:
        """The bank of a drive built on its own (filled in by the drive)."""
        bank = cls.__new__(cls)
        bank._allocate(1, period_s, counter_modulus, True)
        bank.drives = ()
        return bank

    def _allocate(self, n: int, period_s: float, modulus: int, compiled: bool) -> None:
        self.n = n
        self.period_s = period_s
        self.f = np.zeros((len(_FLOAT_ROWS), n))
        self.i = np.zeros((len(_INT_ROWS), n), dtype=np.int64)
        self.i[MODULUS] = modulus
        self.f[ENC_SCALE] = self.f[ENC_TO_RAD] = self.f[ENC_ALPHA] = 1.0
        self.i[ENC_KERNEL] = self.i[ENC_SPAN] = 1
        # the encoders' delay lines (widened by _set_encoder for a longer latency)
        self.ring_p = np.zeros((n, 1))
        self.ring_g = np.zeros((n, 1), dtype=np.int64)
        # the views the drives' Python code reads and writes through: an element of a
        # memoryview is a Python float or int, at half the cost of a numpy scalar
        # (typed Any: typeshed's memoryview takes neither a 2-d index nor a float)
        self.mf: Any = memoryview(self.f.data)
        self.mi: Any = memoryview(self.i.data)
        self._x = np.zeros(n)
        self._out = self.f[OUT_POS : OUT_TORQUE + 1]
        self._out_ints = self.i[STATE : SENT_CTR + 1]
        self._joint = self.f[JOINT]
        #: the encoders the kernel does not step (with noise), by column
        self.encoders: list[Encoder | None] = [None] * n
        self._sampled: list[tuple[int, Encoder]] = []
        self._kernel = kernel(compiled)

    def _set_encoder(self, k: int, enc: Encoder) -> None:
        """Drive ``k``'s encoder was (re)built: a fresh noiseless one is the kernel's."""
        noiseless = enc.noiseless
        f = self.f
        i = self.i
        i[ENC_KERNEL, k] = noiseless
        i[ENC_HAS_PREV, k] = i[ENC_START, k] = i[ENC_COUNT, k] = 0
        span = i[ENC_SPAN, k] = enc.latency_samples + 1
        if span > self.ring_p.shape[1]:
            widen = span - self.ring_p.shape[1]
            self.ring_p = np.pad(self.ring_p, ((0, 0), (0, widen)))
            self.ring_g = np.pad(self.ring_g, ((0, 0), (0, widen)))
        f[ENC_SCALE, k] = enc.counts_per_rad
        f[ENC_TO_RAD, k] = enc.rad_per_count
        f[ENC_ALPHA, k] = enc.alpha
        f[ENC_PREV, k] = f[ENC_V, k] = 0.0
        self.encoders[k] = None if noiseless else enc
        self._sampled = [(c, e) for c, e in enumerate(self.encoders) if e is not None]

    # -- the cycle --------------------------------------------------------------------
    def _sample_python(self, q: Sequence[float], periods: int, lo: int, hi: int) -> None:
        f = self.f
        for k, enc in self._sampled:
            if lo <= k < hi:
                f[POS, k], f[VEL, k] = enc.sample(q[k - lo], periods)

    def _sync(
        self, q: Sequence[float], now_s: float, periods: int, lo: int, hi: int, drain: bool = True
    ) -> list[Any]:
        """SYNC on drives ``lo..hi-1`` (``q``: their true positions): each one's queued
        messages (``drain``; else they stay in its outbox), then its status."""
        x = self._x
        whole = lo == 0 and hi == self.n
        if whole:
            x[:] = q
        else:
            x[lo:hi] = q
        if self._sampled:
            self._sample_python(q, periods, lo, hi)
        rare = self._kernel(
            self.f,
            self.i,
            self.ring_p,
            self.ring_g,
            x,
            now_s,
            periods,
            self.period_s,
            lo,
            hi,
            OP_SYNC,
        )
        if whole:
            pos, vel, torque = self._out.tolist()
            state, cmd, sent = self._out_ints.tolist()
            drives = self.drives
        else:
            pos, vel, torque = self._out[:, lo:hi].tolist()
            state, cmd, sent = self._out_ints[:, lo:hi].tolist()
            drives = self.drives[lo:hi]
        out: list[Any] = []
        for j, d in enumerate(drives):
            if rare and rare >> (lo + j) & 1:
                d.check(now_s)  # the reference's checks, faults, heartbeat
                d.latch()
                status = d.status()
            else:
                status = _new_status(
                    d.node,
                    pos[j],
                    vel[j],
                    torque[j],
                    STATES[state[j]],
                    d._fb,
                    cmd[j],
                    sent[j],
                    d._digest,
                )
            box = d.outbox
            if box and drain:
                out += box
                box.clear()
            out.append(status)
        return out

    def on_sync(self, q_true_rad: Sequence[float], now_s: float, periods: int = 1) -> list[Message]:
        """SYNC on every drive: sample, check, latch, clamp and report.

        Returns what the drives send, in drive order: each drive's queued messages
        (heartbeat, emergency) and then its status, as
        :meth:`ReferenceDrive.on_sync` drive after drive would.
        """
        return self._sync(q_true_rad, now_s, periods, 0, self.n)

    def commit(self, velocity_rad_s: Sequence[float]) -> list[float]:
        """:meth:`ReferenceDrive.commit` for every drive: the joint torques of the coming
        physics interval at the true velocities ``velocity_rad_s``; counts the clamps."""
        x = self._x
        x[:] = velocity_rad_s
        self._kernel(
            self.f, self.i, self.ring_p, self.ring_g, x, 0.0, 0, self.period_s, 0, self.n, OP_COMMIT
        )
        out: list[float] = self._joint.tolist()
        return out

    def end_interval(self, recompute: bool = True) -> None:
        """:meth:`ReferenceDrive.end_interval` for every drive."""
        op = OP_END_RECOMPUTE if recompute else OP_END
        self._kernel(
            self.f, self.i, self.ring_p, self.ring_g, self._x, 0.0, 0, self.period_s, 0, self.n, op
        )

    def applied_torques(self) -> list[float]:
        """The setpoints committed for the last physics interval."""
        out: list[float] = self.f[APPLIED].tolist()
        return out


class ReferenceBank:
    """The same interface as :class:`DriveBank` over n scalar
    :class:`~firmware_sim.reference.ReferenceDrive` objects stepped one after the
    other: the baseline the bank is proven and timed against, and what the virtual
    exoskeleton steps in lockstep (see :func:`make_bank`)."""

    def __init__(
        self,
        nodes: Sequence[int],
        settings: Sequence[DriveSettings],
        *,
        period_s: float,
        counter_modulus: int = 256,
        defects: int = 0,
        seeds: Sequence[int] | None = None,
        windows: Sequence[StatusWindow] | None = None,
    ) -> None:
        n = len(nodes)
        seeds, windows = _per_drive(nodes, settings, seeds, windows)
        self.n = n
        self.drives: tuple[ReferenceDrive, ...] = tuple(
            ReferenceDrive(
                node,
                settings[k],
                period_s=period_s,
                counter_modulus=counter_modulus,
                defects=defects,
                seed=seeds[k],
                window=windows[k],
            )
            for k, node in enumerate(nodes)
        )

    def on_sync(self, q_true_rad: Sequence[float], now_s: float, periods: int = 1) -> list[Message]:
        """:meth:`DriveBank.on_sync`: each drive's :meth:`~ReferenceDrive.on_sync`."""
        out: list[Message] = []
        for d, q in zip(self.drives, q_true_rad, strict=True):
            status = d.on_sync(q, now_s, periods)
            box = d.outbox
            if box:
                out += box
                box.clear()
            out.append(status)
        return out

    def commit(self, velocity_rad_s: Sequence[float]) -> list[float]:
        """:meth:`DriveBank.commit`: each drive's :meth:`~ReferenceDrive.commit`."""
        return [d.commit(v) for d, v in zip(self.drives, velocity_rad_s, strict=True)]

    def end_interval(self, recompute: bool = True) -> None:
        """:meth:`DriveBank.end_interval`: each drive's."""
        for d in self.drives:
            d.end_interval(recompute)

    def applied_torques(self) -> list[float]:
        """The setpoints committed for the last physics interval."""
        return [d.applied_torque_nm for d in self.drives]


def make_bank(
    compiled: bool,
    nodes: Sequence[int],
    settings: Sequence[DriveSettings],
    **kw: Any,
) -> DriveBank | ReferenceBank:
    """The drives of an exoskeleton: the compiled :class:`DriveBank`, or the
    :class:`ReferenceBank` of scalar drives (the same frames and torques, bit for bit).

    What decides (``docs/performance.md``): the bank's step is ≈ 1.5x cheaper than
    the scalar drives' (≈ 7 µs a cycle at 5 drives, 11 at 8), but a process pays
    ≈ 1.1 s and ≈ 120 MiB to import numba and load the kernel. A realtime session
    spends its start-up before the clock starts and its cycles against a deadline:
    the bank. A lockstep session's time is its length: the default 20 s session ran
    11 % longer with the bank, so lockstep steps the scalar drives.
    """
    if compiled:
        return DriveBank(nodes, settings, **kw)
    return ReferenceBank(nodes, settings, **kw)


# -- a drive as a column of the bank ------------------------------------------------------
def _float_field(row: int) -> property:
    def get(self: Drive) -> float:
        value: float = self._bank.mf[row, self._k]
        return value

    def put(self: Drive, value: float) -> None:
        self._bank.mf[row, self._k] = float(value)

    return property(get, put)


def _int_field(row: int, flag: bool) -> property:
    if flag:

        def get(self: Drive) -> Any:
            return bool(self._bank.mi[row, self._k])

    else:

        def get(self: Drive) -> Any:
            return self._bank.mi[row, self._k]

    def put(self: Drive, value: Any) -> None:
        self._bank.mi[row, self._k] = int(value)

    return property(get, put)


def _mirrored_field(row: int, mirror: str, flag: bool) -> property:
    """A field only Python writes (the kernel reads it): read from a slot of the drive,
    written to the slot and the bank."""
    read = operator.attrgetter(mirror)

    def put(self: Drive, value: Any) -> None:
        value = bool(value) if flag else int(value)
        object.__setattr__(self, mirror, value)
        self._bank.mi[row, self._k] = int(value)

    return property(read, put)


def _optional_field(row: int, has: int) -> property:
    def get(self: Drive) -> float | None:
        k = self._k
        bank = self._bank
        value: float = bank.mf[row, k]
        return value if bank.mi[has, k] else None

    def put(self: Drive, value: float | None) -> None:
        k = self._k
        bank = self._bank
        bank.mi[has, k] = value is not None
        if value is not None:
            bank.mf[row, k] = float(value)

    return property(get, put)


_CW_ENABLE = int(ControlWord.ENABLE)


class Drive(ReferenceDrive):
    """Firmware of one joint drive: a column of a :class:`DriveBank`.

    The same parameters as :class:`~firmware_sim.reference.ReferenceDrive`; built
    alone it is the only drive of a bank of its own (``bank``: the bank and column,
    when :class:`DriveBank` builds it). Its SYNC, commit and end of interval are the
    bank's kernel on its column; its events are the reference's code.
    """

    __slots__ = ("_bank", "_k", "_m_receipt", "_m_state")
    _m_state: int
    _m_receipt: bool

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
        bank: tuple[DriveBank, int] | None = None,
    ) -> None:
        if bank is None:
            own = DriveBank._alone(period_s, counter_modulus)
            own.drives = (self,)
            bank = (own, 0)
        self._bank, self._k = bank
        super().__init__(
            node,
            settings,
            period_s=period_s,
            counter_modulus=counter_modulus,
            defects=defects,
            seed=seed,
            window=window,
        )

    @property
    def bank(self) -> DriveBank:
        """The bank this drive is a column of."""
        return self._bank

    @property
    def column(self) -> int:
        """This drive's column in :attr:`bank`."""
        return self._k

    def _apply_settings(self) -> None:
        super()._apply_settings()
        self._bank._set_encoder(self._k, self._encoder)

    def on_command(self, sp: TorqueSetpoint, counter: int, now_s: float) -> None:
        """A valid command slot for this drive (see :meth:`ReferenceDrive.on_command`).

        The steady state (ENABLED, ENABLE, ``apply_at = "sync"``: the command waits
        for the next SYNC) is written straight into the bank; anything else is the
        reference's."""
        if sp.control == _CW_ENABLE and self._m_state == ENABLED and not self._m_receipt:
            self.commands += 1
            self.e2e_consecutive = 0
            bank = self._bank
            k = self._k
            mf = bank.mf
            mi = bank.mi
            mf[LAST_VALID, k] = now_s
            mf[PENDING, k] = sp.torque_nm
            mi[HAS_PENDING, k] = 1
            mi[PENDING_CTR, k] = counter
            return
        super().on_command(sp, counter, now_s)

    def sample(self, q_true_rad: float, now_s: float, periods: int = 1) -> None:
        """Sample the encoder at ``now_s``; limit checks; watchdog."""
        bank = self._bank
        k = self._k
        if bank.encoders[k] is not None:  # with noise: the Encoder's, as the reference
            super().sample(q_true_rad, now_s, periods)
            return
        bank._x[k] = q_true_rad
        x = bank._x
        bank._kernel(
            bank.f,
            bank.i,
            bank.ring_p,
            bank.ring_g,
            x,
            now_s,
            periods,
            bank.period_s,
            k,
            k + 1,
            OP_SAMPLE,
        )
        self.check(now_s)

    def on_sync(self, q_true_rad: float, now_s: float, periods: int = 1) -> Any:
        """SYNC (:meth:`ReferenceDrive.on_sync`): the bank's step on this column.

        Messages queued on the way (heartbeat, emergency) are in :attr:`outbox`."""
        k = self._k
        return self._bank._sync((q_true_rad,), now_s, periods, k, k + 1, drain=False)[0]

    def commit(self, velocity_rad_s: float) -> float:
        """:meth:`ReferenceDrive.commit`: the bank's step on this column."""
        bank = self._bank
        k = self._k
        bank._x[k] = velocity_rad_s
        bank._kernel(
            bank.f,
            bank.i,
            bank.ring_p,
            bank.ring_g,
            bank._x,
            0.0,
            0,
            bank.period_s,
            k,
            k + 1,
            OP_COMMIT,
        )
        return float(bank.f[JOINT, k])

    def end_interval(self, recompute: bool = True) -> None:
        """:meth:`ReferenceDrive.end_interval`: the bank's step on this column."""
        bank = self._bank
        k = self._k
        op = OP_END_RECOMPUTE if recompute else OP_END
        bank._kernel(
            bank.f, bank.i, bank.ring_p, bank.ring_g, bank._x, 0.0, 0, bank.period_s, k, k + 1, op
        )


def _install_fields(cls: Any) -> None:
    for attr, name in _FLOAT_ROWS:
        if attr is not None and attr not in _OPTIONAL:
            setattr(cls, attr, _float_field(_F[name]))
    for attr, name in _INT_ROWS:
        if attr in _MIRRORED:
            setattr(cls, attr, _mirrored_field(_I[name], _MIRRORED[attr], attr in _FLAGS))
        elif attr is not None:
            setattr(cls, attr, _int_field(_I[name], attr in _FLAGS))
    for attr, (name, has) in _OPTIONAL.items():
        setattr(cls, attr, _optional_field(_F[name], _I[has]))


_install_fields(Drive)
