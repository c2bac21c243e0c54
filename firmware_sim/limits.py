"""The drive's safety limits as pure functions: the torque clamp and the fault checks.

Every path of the drive firmware (the scalar reference :class:`~firmware_sim.reference.
ReferenceDrive`, and the bus side that feeds it) decides with these: one amplitude/slew
clamp, one test per fault cause, one status-window map. The array twins (``*_array``)
take the same arguments as arrays, for drives stepped as one bank, and are held bit
for bit equal to the scalar ones by ``tests/firmware/test_limits.py``. (A numpy bank
built on them cost 2–2.6× the scalar drives at 5–8 drives, numpy's fixed cost per
call; the bank of :mod:`firmware_sim.bank` is a compiled loop over the same
decisions, held to the reference by ``tests/firmware/test_bank.py``.)
"""

from __future__ import annotations

from typing import TypeVar

import numpy as np
import numpy.typing as npt

FloatArray = npt.NDArray[np.float64]
BoolArray = npt.NDArray[np.bool_]
_F = TypeVar("_F", float, FloatArray)

#: float round-off allowed on the slew comparison (far below the 1 mN·m wire LSB): a
#: request exactly at the limit differs from base ± step by round-off (0.031 - 0.011 >
#: 0.02), which is not a clamp; anything beyond is
ROUND_OFF_NM = 1e-12


def slew_window(base_nm: _F, step_nm: _F) -> tuple[_F, _F]:
    """The torques one interval may reach from ``base_nm``: ``(base − step, base + step)``
    (``step_nm`` = rate limit × T; scalars or arrays). Both clamps take their bound here."""
    return base_nm - step_nm, base_nm + step_nm


def clamp_torque(
    request_nm: float,
    base_nm: float,
    limit_nm: float,
    step_nm: float,
    *,
    amplitude: bool = True,
    slew: bool = True,
) -> tuple[float, bool, bool]:
    """The torque a drive applies for ``request_nm``: (torque, amplitude clamped, slew clamped).

    First ``|u| ≤ limit_nm`` (if ``amplitude``), then ``|u − base_nm| ≤ step_nm`` (if
    ``slew``; ``step_nm`` = rate limit × T, ``base_nm`` the previous interval's torque).
    """
    u = request_nm
    amp = rate = False
    if amplitude:
        if u > limit_nm:
            u, amp = limit_nm, True
        elif u < -limit_nm:
            u, amp = -limit_nm, True
    if slew:
        down, up = slew_window(base_nm, step_nm)
        if u > up + ROUND_OFF_NM:
            u, rate = up, True
        elif u < down - ROUND_OFF_NM:
            u, rate = down, True
    return u, amp, rate


def clamp_torque_array(
    request_nm: FloatArray,
    base_nm: FloatArray,
    limit_nm: FloatArray,
    step_nm: FloatArray,
    amplitude: BoolArray,
    slew: BoolArray,
) -> tuple[FloatArray, BoolArray, BoolArray]:
    """:func:`clamp_torque` for n drives at once (shape (n,) each, the flags per drive)."""
    hi = amplitude & (request_nm > limit_nm)
    lo = amplitude & (request_nm < -limit_nm)
    u = np.where(hi, limit_nm, np.where(lo, -limit_nm, request_nm))
    amp = hi | lo
    down, up = slew_window(base_nm, step_nm)
    rate_hi = slew & (u > up + ROUND_OFF_NM)
    rate_lo = slew & ~rate_hi & (u < down - ROUND_OFF_NM)
    u = np.where(rate_hi, up, np.where(rate_lo, down, u))
    return u, amp, rate_hi | rate_lo


def position_fault(position_rad: float, lo_rad: float, hi_rad: float, enabled: bool) -> bool:
    """POSITION_LIMIT: the checked position is outside ``[lo_rad, hi_rad]``."""
    return enabled and not lo_rad <= position_rad <= hi_rad


def position_fault_array(
    position_rad: FloatArray, lo_rad: FloatArray, hi_rad: FloatArray, enabled: BoolArray
) -> BoolArray:
    """:func:`position_fault` for n drives."""
    inside = (lo_rad <= position_rad) & (position_rad <= hi_rad)
    return enabled & ~inside


def speed_fault(velocity_rad_s: float, limit_rad_s: float) -> bool:
    """OVER_SPEED: ``|v| > limit_rad_s``."""
    return abs(velocity_rad_s) > limit_rad_s


def speed_fault_array(velocity_rad_s: FloatArray, limit_rad_s: FloatArray) -> BoolArray:
    """:func:`speed_fault` for n drives."""
    return np.abs(velocity_rad_s) > limit_rad_s


def watchdog_expired(now_s: float, last_valid_s: float, timeout_s: float) -> bool:
    """WATCHDOG: no valid command for longer than ``timeout_s`` (its float tolerance
    included by the caller)."""
    return now_s - last_valid_s > timeout_s


def watchdog_expired_array(
    now_s: float, last_valid_s: FloatArray, timeout_s: FloatArray
) -> BoolArray:
    """:func:`watchdog_expired` for n drives."""
    return (now_s - last_valid_s) > timeout_s


def saturate(value: float, bound: float) -> float:
    """``value`` limited to ``[-bound, bound]`` (a status signal's range)."""
    return bound if value > bound else -bound if value < -bound else value


def saturate_array(value: FloatArray, bound: FloatArray) -> FloatArray:
    """:func:`saturate` for n values."""
    return np.where(value > bound, bound, np.where(value < -bound, -bound, value))


def roll_over(position_rad: float, lo_rad: float, hi_rad: float, span_rad: float) -> float:
    """The position register of the status frame: ``lo + (q − lo) mod span`` outside
    ``[lo, hi)``, the position itself inside."""
    if lo_rad <= position_rad < hi_rad:
        return position_rad
    return lo_rad + (position_rad - lo_rad) % span_rad
