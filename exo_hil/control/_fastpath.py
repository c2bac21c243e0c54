"""The paper's box-constrained FFDL-MFACC step as one closure (the hot path).

:class:`~exo_hil.control.mfacc.FFDLMFACC` routes a step here when the QP is the
paper's box problem (no envelope; backend ``"clip"``/``"auto"``, or ``"hildreth"``
whose Algorithm 1 provably ends at the clip, see
:func:`~exo_hil.control.qp.hildreth_box_sweeps`), no ``u_applied`` was reported
and the increment box is known to be non-empty (u(s-1) is our own command). The
arithmetic is the general path's, in the same order, so both give bit-identical
commands (``tests/control/test_fastpath.py``).

Why a closure: at n = 5 one numpy call on a small array costs ~0.7 µs here and a
Python attribute look-up ~30-50 ns; binding every buffer, ufunc and constant as a
closure variable leaves ~20 numpy calls and little else. Further savings:

- one dot product over ``[Δy(s); 0; r; q]`` checks y, y_d and q for NaN/inf (the
  slow checks run only to name the culprit);
- the amplitude part of eq. (15) is skipped while no joint can reach U_min/U_max
  in one step (tracked with a Python float that shrinks by the largest rate each
  step and is recomputed from u when it runs out): the clip would be a no-op;
- ufuncs get their output positionally (keyword parsing costs ~0.4 µs a call).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import TYPE_CHECKING, Any, NoReturn

import numpy as np
from numpy.typing import ArrayLike

from exo_hil.control._checks import FloatArray, vector
from exo_hil.control.qp import QPStatus
from exo_hil.errors import ControlError, SolverError

if TYPE_CHECKING:  # pragma: no cover
    from exo_hil.control.mfacc import FFDLMFACC

FastStep = Callable[[ArrayLike, ArrayLike, "ArrayLike | None", "ArrayLike | None"], FloatArray]
_F64 = np.dtype(np.float64)


def _reject(n: int, y: ArrayLike, yd: ArrayLike, q: ArrayLike | None) -> NoReturn:
    """Raise the ControlError that names the bad input (slow path)."""
    vector(y, n, "y (rad/s)")
    vector(yd, n, "y_ref_next (rad/s)")
    if q is not None:
        vector(q, n, "q (rad)")
    raise ControlError(f"expected y, y_ref_next and q with |x| < 1e150, got {y!r}, {yd!r}, {q!r}")


def make_box_step(
    ctrl: FFDLMFACC,
    clip: Any,
    govern: Callable[[FloatArray, FloatArray | None], FloatArray] | None = None,
    rows_step: Callable[[FloatArray, FloatArray | None], None] | None = None,
    needs_q: bool = False,
) -> FastStep:
    """Build the hot-path step of ``ctrl`` (state lives in ``ctrl``'s buffers).

    ``clip`` is the clip ufunc. With an envelope, ``govern(y_d, q)`` returns the
    governed reference and ``rows_step(y_d, q)`` runs after the clip of Θ_unc has been
    written to Δu(s-1): it checks the envelope rows and, if one is violated, replaces
    that increment with the projected QP solution. Rebuild after ``ctrl.reset()``.
    """
    n = ctrl.n
    shape = (n,)
    est = ctrl.estimator
    update = est.kernel()
    dy, r, spare, check = est.dy, est.r, est.spare, est.check
    dy_prev, du_prev = est.dy_prev, est.du_prev
    z, a, neg_psi2_t = est.z, est.a, est.neg_psi2_t
    y_prev, u_m1 = ctrl._y_prev, ctrl._u_m1
    e, th_unc, inv = ctrl._e, ctrl._th_unc, ctrl._inv_e
    nrg = ctrl._neg_rho_gamma
    lam = ctrl.lam
    lim = ctrl.limits
    du_min, du_max = lim.du_min, lim.du_max
    u_box, amp, amp_lo, amp_hi = ctrl._u_box, ctrl._amp, ctrl._amp_lo, ctrl._amp_hi
    # The amplitude clip is a no-op while u_j + du_max_j <= U_max_j and
    # u_j + du_min_j >= U_min_j for all j; `room` is a lower bound of the smallest of
    # those margins, minus a round-off guard.
    hi_lim = (lim.u_max - lim.du_max).tolist()
    lo_lim = (lim.u_min - lim.du_min).tolist()
    rate = max(float(np.max(lim.du_max)), float(-np.min(lim.du_min)))
    guard = 1e-9 * (1.0 + float(np.max(np.abs(np.concatenate([lim.u_min, lim.u_max])))))
    room = -1.0  # unknown: recompute on the first step
    sub, mul, add = np.subtract, np.multiply, np.add
    ndarray = np.ndarray
    isfinite = math.isfinite
    check_row = check.reshape(1, -1)
    one = np.empty(1)
    item = one.item

    # u_applied keeps the box non-empty iff U_min - du_max <= u <= U_max - du_min
    ua_lo = (lim.u_min - lim.du_max).tolist()
    ua_hi = (lim.u_max - lim.du_min).tolist()
    general = ctrl._step_general

    def step(y: ArrayLike, yd: ArrayLike, q: ArrayLike | None, ua: ArrayLike | None) -> FloatArray:
        nonlocal room
        if ua is not None:
            if type(ua) is not ndarray or ua.dtype is not _F64 or ua.shape != shape:
                ua = vector(ua, n, "u_applied (N·m)")
            ual = ua.tolist()
            if not isfinite(sum(ual)):
                vector(ua, n, "u_applied (N·m)")  # raises, naming the entry
            if not all(lo <= v <= hi for lo, v, hi in zip(ua_lo, ual, ua_hi, strict=True)):
                return general(y, yd, q, ua)  # an empty box for some joint (spec §4)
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
            sub(du_prev, u_m1, du_prev)
            u_m1[...] = ua
            room = min(  # u(s-1) came from outside: its amplitude margin, afresh
                min(h - u for h, u in zip(hi_lim, ual, strict=True)),
                min(u - lo for lo, u in zip(lo_lim, ual, strict=True)),
            )
        n2 = update()  # eqs. (22)-(24)
        z.dot(a, e)  # e*(s) = y_d(s+1) - y(s) - ψ̂1 Δy(s)
        neg_psi2_t.dot(e, th_unc)
        mul(th_unc, nrg, th_unc)
        inv[()] = 1.0 / (lam + n2)
        mul(th_unc, inv, th_unc)  # Θ_unc, eq. (25) with ξ = 0
        clip(th_unc, du_min, du_max, du_prev)  # Θ*(s) -> the next Δu(s-1)
        if room < guard:
            ul = u_m1.tolist()
            room = min(
                min(h - u for h, u in zip(hi_lim, ul, strict=True)),
                min(u - lo for lo, u in zip(lo_lim, ul, strict=True)),
            )
            if room < guard:
                sub(u_box, u_m1, amp)
                clip(du_prev, amp_lo, amp_hi, du_prev)
        if rows_step is not None:
            rows_step(ydv, q)
        room -= rate
        dy_prev[...] = dy
        y_prev[...] = yv
        add(u_m1, du_prev, u_m1)
        if rows_step is None:
            ctrl._fast_last = True  # `last` counts this as a step
        return u_m1.copy()

    return step


def make_rows_step(ctrl: FFDLMFACC, clip: Any) -> Callable[[FloatArray, FloatArray | None], None]:
    """The envelope part of the hot path (``rows_step`` of :func:`make_box_step`).

    Δu(s-1) holds the clip of Θ_unc; it is kept if it satisfies every row with zero
    slack (then it is the exact optimum of the soft QP), else the QP is solved and
    its solution, projected into the hard box, replaces it.
    """
    rows, solver = ctrl._rows, ctrl._solver
    assert rows is not None and solver is not None
    n = ctrl.n
    th, npt, e, th_unc, th_qp = ctrl._du_prev, ctrl._neg_psi2_t, ctrl._e, ctrl._th_unc, ctrl._th_qp
    G, hv, P, qv = ctrl._G, ctrl._hv, ctrl._P, ctrl._qv
    lb, ub, x_lb, x_ub = ctrl._lb, ctrl._ub, ctrl._xlb, ctrl._xub
    p_slack, slack_diag = ctrl._p_slack, ctrl._slack_diag
    u_m1, lim = ctrl._u_m1, ctrl.limits
    inactive, fill = rows.inactive, rows.fill
    name = solver.name

    def rows_step(yd: FloatArray, q: FloatArray | None) -> None:
        ctrl._steps += 1
        ctrl._backend_used = name
        if inactive(th, yd, e, npt, q):
            ctrl._status = QPStatus.SOLVED
            ctrl._iters = 0
            ctrl._viol_src = None  # box, rows and excess are all exactly 0
            th_qp[...] = th
            return
        fill(G, hv, npt, rows.y0, q, bounds_ready=True)
        np.subtract(lim.u_min, u_m1, out=lb)
        np.maximum(lb, lim.du_min, out=lb)
        np.subtract(lim.u_max, u_m1, out=ub)
        np.minimum(ub, lim.du_max, out=ub)
        np.negative(th_unc, out=qv[:n])  # F / E = -Θ_unc
        rows.slack_weights(npt, p_slack)
        P[slack_diag] = p_slack
        res = solver.solve(P, qv, G, hv, x_lb=x_lb, x_ub=x_ub)
        ctrl._status = res.status
        ctrl._iters = res.iterations
        if not res.status.usable:
            if ctrl.on_qp_failure == "raise":
                raise SolverError(
                    f"QP backend {name!r} returned status {res.status.value} "
                    f"after {res.iterations} iterations; expected solved or max_iter"
                )
            th_qp[...] = th  # fall back to the clip already in Δu(s-1)
            ctrl._viol_src = None
            return
        x = res.x
        th_qp[...] = x[:n]
        clip(x[:n], lb, ub, th)
        ctrl._viol_src = (x, lb, ub, G, hv, True)

    return rows_step
