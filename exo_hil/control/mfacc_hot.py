"""FFDL-MFACC's hot steps: the checked step's kernels in the same order, minus checks.

Built from the in-place kernels of :mod:`~exo_hil.control.mfacc_kernels` over one
controller's workspace, so they give the checked step's commands and state bit for
bit (``tests/control/test_fastpath.py``, ``tests/control/test_delay_fastpath.py``).

The hot steps (:func:`make_box_step`, :func:`make_delay_step`) only skip checks: the
input checks are one dot product over the inputs (the checked step then names the
culprit), and the amplitude part of eq. (15) is skipped while no joint can reach
U_min/U_max in one step (tracked with a Python float that shrinks by the largest
rate per step), where it is exactly the rate box. A step they cannot take (first
step with a delay, bad or odd inputs, an empty box) goes to the checked step before
any state changes. ufuncs get their output positionally (keyword parsing costs ~0.4
µs a call), except maximum/minimum (numpy 2 warns there).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any, NoReturn

import numpy as np
from numpy.typing import ArrayLike

from exo_hil.control._checks import FloatArray, vector
from exo_hil.control.envelope import EnvelopeRows
from exo_hil.control.estimator import PPJMEstimator
from exo_hil.control.limits import ActuatorLimits
from exo_hil.control.mfacc_kernels import (
    box_kernel,
    commit_kernel,
    delayed_commit_kernel,
    delayed_error_kernel,
    error_kernel,
)
from exo_hil.control.mfacc_workspace import MFACCWorkspace
from exo_hil.errors import ControlError

__all__ = ["HotStep", "make_box_step", "make_delay_step"]

#: a step of the law: ``(y, y_ref_next, q, u_applied) -> u(s)``
HotStep = Callable[[ArrayLike, ArrayLike, "ArrayLike | None", "ArrayLike | None"], FloatArray]
_F64 = np.dtype(np.float64)


def _reject(n: int, y: ArrayLike, yd: ArrayLike, q: ArrayLike | None) -> NoReturn:
    """Raise the ControlError that names the bad input."""
    vector(y, n, "y (rad/s)")
    vector(yd, n, "y_ref_next (rad/s)")
    if q is not None:
        vector(q, n, "q (rad)")
    raise ControlError(f"expected y, y_ref_next and q with |x| < 1e150, got {y!r}, {yd!r}, {q!r}")


def _rate(limits: ActuatorLimits) -> tuple[float, float]:
    """(largest rate per sample, round-off guard of the amplitude margins)."""
    rate = max(float(np.max(limits.du_max)), float(-np.min(limits.du_min)))
    scale = float(np.max(np.abs(np.concatenate([limits.u_min, limits.u_max]))))
    return rate, 1e-9 * (1.0 + scale)


def make_box_step(
    ws: MFACCWorkspace,
    est: PPJMEstimator,
    increment: Callable[[float], None],
    checked: HotStep,
    clip: Any,
    rows: EnvelopeRows | None = None,
    envelope: Callable[[FloatArray, FloatArray, FloatArray | None, bool], None] | None = None,
) -> HotStep:
    """The hot step without a delay: the box problem, or the envelope's rows.

    A reported ``u_applied`` that would empty a box goes to ``checked`` (the
    controller's checked step). ``rows``/``envelope``: the envelope's reference
    governor and :func:`envelope_kernel` with Θ = ``ws.du_prev``. Rebuild after the
    controller's ``reset()``.
    """
    n = ws.n
    shape = (n,)
    error = error_kernel(ws, est)
    commit = commit_kernel(ws)
    dy, r, spare, check = ws.dy, ws.ref_error, est.spare, est.check
    du_prev, y_prev, u_prev = ws.du_prev, ws.y_prev, ws.u_prev
    th_unc = ws.theta_unc
    lim = ws.limits
    du_min, du_max = lim.du_min, lim.du_max
    u_range, room_buf, room_lo, room_hi = ws.u_range, ws.range_room, *ws.range_room
    # The amplitude clip is a no-op while u_j + du_max_j <= U_max_j and
    # u_j + du_min_j >= U_min_j for all j; `room` is a lower bound of the smallest of
    # those margins, minus a round-off guard.
    hi_lim = (lim.u_max - lim.du_max).tolist()
    lo_lim = (lim.u_min - lim.du_min).tolist()
    rate, guard = _rate(lim)
    room = -1.0  # unknown: recompute on the first step
    room_at = -1  # ... valid while ws.steps == room_at (the last step was this one's)
    sub, add = np.subtract, np.add
    ndarray = np.ndarray
    isfinite = math.isfinite
    check_row = check.reshape(1, -1)
    one = np.empty(1)
    item = one.item
    govern = rows.govern if rows is not None else None
    needs_q = rows is not None and rows.needs_q
    # u_applied keeps the box non-empty iff U_min - du_max <= u <= U_max - du_min
    ua_lo = (lim.u_min - lim.du_max).tolist()
    ua_hi = (lim.u_max - lim.du_min).tolist()

    def step(y: ArrayLike, yd: ArrayLike, q: ArrayLike | None, ua: ArrayLike | None) -> FloatArray:
        nonlocal room, room_at
        steps = ws.steps  # a checked step in between moved u(s-1): `room` is stale then
        if ua is not None:
            if type(ua) is not ndarray or ua.dtype is not _F64 or ua.shape != shape:
                ua = vector(ua, n, "u_applied (N·m)")
            ual = ua.tolist()
            if not isfinite(sum(ual)):
                vector(ua, n, "u_applied (N·m)")  # raises, naming the entry
            if not all(lo <= v <= hi for lo, v, hi in zip(ua_lo, ual, ua_hi, strict=True)):
                return checked(y, yd, q, ua)  # an empty box for some joint (spec §4)
        yv = y if type(y) is ndarray and y.dtype is _F64 else np.asarray(y, dtype=_F64)
        ydv = yd if type(yd) is ndarray and yd.dtype is _F64 else np.asarray(yd, dtype=_F64)
        if yv.shape != shape or ydv.shape != shape:
            _reject(n, y, yd, q)
        if q is not None:
            if type(q) is not ndarray or q.shape != shape:
                q = vector(q, n, "q (rad)")
            spare[...] = q
        elif needs_q:
            raise ControlError("expected q (rad, shape (n,)) with range-of-motion limits, got None")
        if govern is not None:
            ydv = govern(ydv, q)  # NaN in y_d or q propagates into r or the check
        sub(yv, y_prev, dy)
        sub(ydv, yv, r)
        check_row.dot(check, one)
        if not isfinite(item()):  # Δy(s), r and q (or a stale, valid q)
            spare[...] = 0.0  # a rejected q must not poison the next check
            _reject(n, y, yd, q)
        if ua is not None:  # du_prev holds u_cmd(s-1) - u(s-2): make it u_applied(s-1) - u(s-2)
            add(du_prev, ua, du_prev)
            sub(du_prev, u_prev, du_prev)
            u_prev[...] = ua
            room = min(  # u(s-1) came from outside: its amplitude margin, afresh
                min(h - u for h, u in zip(hi_lim, ual, strict=True)),
                min(u - lo for lo, u in zip(lo_lim, ual, strict=True)),
            )
            room_at = steps
        increment(error())
        clip(th_unc, du_min, du_max, du_prev)  # Θ*(s) -> the next Δu(s-1)
        if room_at != steps or room < guard:
            ul = u_prev.tolist()
            room = min(
                min(h - u for h, u in zip(hi_lim, ul, strict=True)),
                min(u - lo for lo, u in zip(lo_lim, ul, strict=True)),
            )
            if room < guard:
                sub(u_range, u_prev, room_buf)
                clip(du_prev, room_lo, room_hi, du_prev)
        if envelope is not None:
            envelope(du_prev, ydv, q, False)
        else:
            ws.hot_last = True  # the reports: the box problem's clip, no record kept
        room -= rate  # for u(s), the next u(s-1) if no u_applied comes
        room_at = ws.steps = steps + 1
        commit(yv)
        return u_prev.copy()

    return step


def make_delay_step(
    ws: MFACCWorkspace,
    est: PPJMEstimator,
    delay: int,
    increment: Callable[[float], None],
    checked: HotStep,
    clip: Any,
    deadband: Callable[[FloatArray, FloatArray, FloatArray], None] | None = None,
) -> HotStep:
    """The hot step with input-delay compensation (d = ``delay`` >= 1), box problem.

    The checked step's kernels in the same order, so commands and state are
    bit-identical. What it skips: the input checks are one dot product over
    ``[y | y_d | q]`` (below 1e300, i.e. every ``|x| < 1e150``, the checked step's
    checks pass too; otherwise the step goes to the checked step, which raises or,
    for large finite inputs, takes it); eq. (15)'s amplitude part while no joint can
    reach U_min/U_max from u(s-1) in one step (then the box is the rate box exactly and
    the final clip into [U_min, U_max] a no-op); u(s-1) is not copied when
    ``u_applied`` is given (it is the base of u(s) itself).

    Goes to the checked step (before any state changes): the first step (y_d(s) is
    not known yet), inputs that are not float64 ndarrays of shape (n,), inputs the
    check rejects, and an empty increment box (spec §4).
    """
    n = ws.n
    shape = (n,)
    error = delayed_error_kernel(ws, est, delay)
    box = box_kernel(ws, ws.limits)
    commit = delayed_commit_kernel(ws, clip)
    inputs = ws.inputs
    in_y, in_ref, in_q = inputs[:n], inputs[n : 2 * n], inputs[2 * n :]
    inputs_row = inputs.reshape(1, -1)
    th_unc, th_qp = ws.theta_unc, ws.theta_qp
    u_prev, base_buf = ws.u_prev, ws.u_base
    lim = ws.limits
    du_min, du_max = lim.du_min, lim.du_max
    lbv, ubv = ws.box_lower, ws.box_upper
    # u_LB = Δu_min and u_UB = Δu_max (and u(s) inside [U_min, U_max]) for every joint
    # when lo_cap < min_j u_j(s-1) and max_j u_j(s-1) < hi_cap, with a round-off guard
    hi_cap = min((lim.u_max - lim.du_max).tolist())
    lo_cap = max((lim.u_min - lim.du_min).tolist())
    cap = min(hi_cap, -lo_cap)  # margin >= cap - max_j |u_j(s-1)|
    rate, guard = _rate(lim)
    room = -1.0  # lower bound of that margin for u(s-1)
    room_at = -1  # ... valid while ws.steps == room_at (the last step was this one's)
    maximum, minimum = np.maximum, np.minimum
    ndarray = np.ndarray
    isfinite = math.isfinite
    fabs = abs
    one = np.empty(1)
    item = one.item
    mv_u_prev, mv_base = u_prev.data, base_buf.data

    def step(y: ArrayLike, yd: ArrayLike, q: ArrayLike | None, ua: ArrayLike | None) -> FloatArray:
        nonlocal room, room_at
        steps = ws.steps
        if (
            steps == 0
            or type(y) is not ndarray
            or y.dtype is not _F64
            or y.shape != shape
            or type(yd) is not ndarray
            or yd.dtype is not _F64
            or yd.shape != shape
        ):
            return checked(y, yd, q, ua)
        if q is not None:
            if type(q) is not ndarray or q.dtype is not _F64 or q.shape != shape:
                return checked(y, yd, q, ua)
            in_q[...] = q
        in_y[...] = y
        in_ref[...] = yd
        inputs_row.dot(inputs, one)
        if not item() < 1e300:  # NaN/inf, or some |x| >= 1e150
            in_q[...] = 0.0  # a rejected q must not stay in the next check
            return checked(y, yd, q, ua)
        if ua is not None:
            if type(ua) is not ndarray or ua.dtype is not _F64 or ua.shape != shape:
                return checked(y, yd, q, ua)
            ual = ua.tolist()
            if not isfinite(sum(ual)):
                return checked(y, yd, q, ua)
            base: FloatArray = ua  # u(s-1) of the box and of u(s) = u(s-1) + Θ*
            margin = cap - max(map(fabs, ual))
            if margin <= guard:  # near a limit, or asymmetric limits: the margin itself
                margin = min(min(ual) - lo_cap, hi_cap - max(ual))
        else:
            mv_base[:] = mv_u_prev  # u(s) is written over u(s-1) below
            base = base_buf
            margin = room
            if room_at != steps or margin <= guard:
                ul = u_prev.tolist()
                margin = min(min(ul) - lo_cap, hi_cap - max(ul))
        near = margin <= guard
        if near:  # eq. (15) in full
            if box(base):
                return checked(y, yd, q, ua)  # an empty box for some joint (spec §4)
            lo_b, hi_b = lbv, ubv
        else:
            lo_b, hi_b = du_min, du_max
        # accepted: from here the state advances exactly as on the checked step
        increment(error(ua))
        maximum(th_unc, lo_b, out=th_qp)
        minimum(th_qp, hi_b, out=th_qp)  # the box QP's solution, eqs. (17)-(18)
        if deadband is not None:
            deadband(th_qp, lo_b, hi_b)
        commit(base, th_qp, near)
        room = margin - rate  # for u(s), the next u(s-1) if no u_applied comes
        room_at = ws.steps = steps + 1
        if not near:  # reports: the box of eq. (15) was [Δu_min, Δu_max] for this step
            ws.far_at = room_at
        return u_prev.copy()

    return step
