"""The paper's box-constrained FFDL-MFACC step as one closure (the hot path).

:class:`~exo_hil.control.mfacc.FFDLMFACC` routes a step here when the QP is the
paper's box problem (no envelope; backend ``"clip"``/``"auto"``, or ``"hildreth"``
whose Algorithm 1 provably ends at the clip, see
:func:`~exo_hil.control.qp.hildreth_box_sweeps`), no ``u_applied`` was reported
and the increment box is known to be non-empty (u(s-1) is our own command). The
arithmetic is the general path's, in the same order, so both give bit-identical
commands (``tests/control/test_fastpath.py``).

With input-delay compensation (``input_delay >= 1``, the runtime's default drives)
the box problem runs through :func:`make_delay_step` instead, which also takes a
reported ``u_applied``; it reproduces the general path bit for bit, state included
(``tests/control/test_delay_fastpath.py``).

Why a closure: at n = 5 one numpy call on a small array costs ~0.7 µs here and a
Python attribute look-up ~30-50 ns; binding every buffer, ufunc and constant as a
closure variable leaves ~20 numpy calls and little else. Further savings:

- one dot product over ``[Δy(s); 0; r; q]`` checks y, y_d and q for NaN/inf (the
  slow checks run only to name the culprit);
- the amplitude part of eq. (15) is skipped while no joint can reach U_min/U_max
  in one step (tracked with a Python float that shrinks by the largest rate each
  step and is recomputed from u when it runs out): the clip would be a no-op;
- ufuncs get their output positionally (keyword parsing costs ~0.4 µs a call),
  except maximum/minimum: numpy 2 deprecates that there (a warning, ~10 µs, per call).
"""

from __future__ import annotations

import math
import operator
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


def make_delay_step(ctrl: FFDLMFACC, clip: Any) -> FastStep:
    """The hot path with input-delay compensation, d = ``input_delay`` >= 1, box problem.

    The step of ``_step_general`` → ``_delayed_update`` → ``_general_step`` (box
    branch, clip or Hildreth-on-box) with the same operations in the same order on
    the same operands: every dot product (the only order-sensitive operations) is
    the same BLAS call with the same shapes, every elementwise operation the same
    IEEE operation (numpy's maximum/minimum, whose signed-zero choice is an
    implementation detail, are the same ufunc calls), so commands and state are
    bit-identical. The savings:

    - y, y_d(s+1) and q are copied into one buffer ``[y | y_d | q]`` whose single
      dot product checks them (below 1e300, i.e. every ``|x| < 1e150``: then the
      general path's checks pass too; otherwise the step is handed to the general
      path, which raises or, for large finite inputs, takes it);
    - ``[Δy(s); y_d(s+1) - y_d(s)] = [y; y_d(s+1)] - [y(s-1); y_d(s)]`` is one
      subtraction into ``w[2n:4n]`` (the estimator's zero block, unused with a
      delay), and ``[ŷ(s+1); y_d(s+2)] = [y; y_d(s+1)] + [Δŷ(s+1); y_d(s+1) -
      y_d(s)]`` one addition (d = 1);
    - the amplitude part of eq. (15) is skipped while no joint can reach U_min/U_max
      from u(s-1) in one step (then ``u_LB = Δu_min``, ``u_UB = Δu_max`` exactly and
      the final clip into [U_min, U_max] is a no-op); a reported ``u_applied`` gives
      that margin directly, our own command bounds it by the largest rate;
    - u(s-1) is not copied in: ``u_applied`` is used where the general path reads
      its copy; u(s) is computed into u(s-1)'s buffer; Δu(s-1) is not restored after
      the estimator (it is overwritten by Θ*(s) at the end); buffer-to-buffer copies
      go through memoryviews (~0.13 µs instead of ~0.45 µs).

    Handed to the general path (before any state changes): the first step (y_d(s)
    is not known yet), inputs that are not float64 ndarrays of shape (n,), inputs
    the check rejects, and an empty increment box (spec §4). After a step the Δy
    slot of the estimator holds Δŷ(s+d) and its zero block y_d(s+1) - y_d(s)
    (scratch: rewritten before they are read).
    """
    n = ctrl.n
    d = ctrl.input_delay
    shape = (n,)
    est = ctrl.estimator
    update = est.kernel()
    w = est.w
    dy, dy_prev, du_prev, r = est.dy, est.dy_prev, est.du_prev, est.r
    dyt = w[2 * n : 4 * n]  # [Δy(s); y_d(s+1) - y_d(s)]
    tslot = w[3 * n : 4 * n]
    neg1, neg2 = est.neg_psi1_t, est.neg_psi2_t  # -ψ̂1ᵀ, -ψ̂2ᵀ: x·(-ψ̂ᵀ) = -ψ̂x
    hist, cur = ctrl._du_hist, ctrl._du_cur
    h0, h_last = hist[0], hist[-1]
    inp = ctrl._inp
    in2, in_y, in_yd, in_q = inp[: 2 * n], inp[:n], inp[n : 2 * n], inp[2 * n :]
    inp_row = inp.reshape(1, -1)
    prev = ctrl._prev  # [y(s-1); y_d(s)]
    yt = ctrl._yt
    yt0, yt1 = yt[:n], yt[n:]  # ŷ(s+d), y_d(s+1+d)
    pa, pb, base_buf = ctrl._pa, ctrl._pb, ctrl._base
    e, th_unc, th_qp, inv = ctrl._e, ctrl._th_unc, ctrl._th_qp, ctrl._inv_e
    nrg = ctrl._neg_rho_gamma
    lam = ctrl.lam
    u_m1 = ctrl._u_m1
    lim = ctrl.limits
    du_min, du_max, u_min, u_max = lim.du_min, lim.du_max, lim.u_min, lim.u_max
    u_box, amp, amp_lo, amp_hi = ctrl._u_box, ctrl._amp, ctrl._amp_lo, ctrl._amp_hi
    lbv, ubv = ctrl._lb, ctrl._ub
    # u_LB = Δu_min and u_UB = Δu_max (and u(s) inside [U_min, U_max]) for every joint
    # when lo_cap < min_j u_j(s-1) and max_j u_j(s-1) < hi_cap, with a round-off guard
    hi_cap = min((u_max - du_max).tolist())
    lo_cap = max((u_min - du_min).tolist())
    cap = min(hi_cap, -lo_cap)  # margin >= cap - max_j |u_j(s-1)|
    rate = max(float(np.max(du_max)), float(-np.min(du_min)))
    guard = 1e-9 * (1.0 + float(np.max(np.abs(np.concatenate([u_min, u_max])))))
    room = -1.0  # lower bound of that margin for u(s-1)
    room_at = -1  # ... valid while ctrl._steps == room_at (the last step was this one's)
    inv_n2 = -1.0  # ||ψ̂2||² that `inv` holds 1 / (λ + ·) of, after a step of this closure
    d_scale = np.array(float(d))
    sub, mul, add, neg = np.subtract, np.multiply, np.add, np.negative
    maximum, minimum = np.maximum, np.minimum
    ndarray = np.ndarray
    isfinite = math.isfinite
    fabs = abs
    lt = operator.lt
    one = np.empty(1)
    item = one.item
    general = ctrl._step_general
    # buffer-to-buffer copies through memoryviews: a memcpy without numpy's dispatch
    mv_du_prev, mv_h0, mv_cur = du_prev.data, h0.data, cur.data
    mv_dy_prev, mv_dy = dy_prev.data, dy.data
    mv_prev, mv_in2 = prev.data, in2.data
    mv_u_m1, mv_base, mv_yt0, mv_in_y = u_m1.data, base_buf.data, yt0.data, in_y.data

    def step(y: ArrayLike, yd: ArrayLike, q: ArrayLike | None, ua: ArrayLike | None) -> FloatArray:
        nonlocal room, room_at, inv_n2
        steps = ctrl._steps
        if (
            steps == 0
            or type(y) is not ndarray
            or y.dtype is not _F64
            or y.shape != shape
            or type(yd) is not ndarray
            or yd.dtype is not _F64
            or yd.shape != shape
        ):
            return general(y, yd, q, ua)
        if q is not None:
            if type(q) is not ndarray or q.dtype is not _F64 or q.shape != shape:
                return general(y, yd, q, ua)
            in_q[...] = q
        in_y[...] = y
        in_yd[...] = yd
        inp_row.dot(inp, one)
        if not item() < 1e300:  # NaN/inf, or some |x| >= 1e150
            in_q[...] = 0.0  # a rejected q must not stay in the next check
            return general(y, yd, q, ua)
        if ua is not None:
            if type(ua) is not ndarray or ua.dtype is not _F64 or ua.shape != shape:
                return general(y, yd, q, ua)
            ual = ua.tolist()
            if not isfinite(sum(ual)):
                return general(y, yd, q, ua)
            base: ArrayLike = ua  # u(s-1) of the box and of u(s) = u(s-1) + Θ*
            margin = cap - max(map(fabs, ual))
            if margin <= guard:  # near a limit, or asymmetric limits: the margin itself
                margin = min(min(ual) - lo_cap, hi_cap - max(ual))
        else:
            mv_base[:] = mv_u_m1  # u(s) is written over u(s-1) below
            base = base_buf
            margin = room
            if room_at != steps or margin <= guard:
                ul = u_m1.tolist()
                margin = min(min(ul) - lo_cap, hi_cap - max(ul))
        near = margin <= guard
        if near:  # eq. (15) in full: u_LB = max(U_min - u, Δu_min), u_UB = min(U_max - u, Δu_max)
            sub(u_box, base, amp)
            maximum(amp_lo, du_min, out=lbv)
            minimum(amp_hi, du_max, out=ubv)
            if any(map(lt, ubv.tolist(), lbv.tolist())):
                return general(y, yd, q, ua)  # an empty box for some joint (spec §4)
            lo_b, hi_b = lbv, ubv
        else:
            lo_b, hi_b = du_min, du_max
        # accepted: from here the state advances exactly as on the general path
        sub(in2, prev, dyt)  # Δy(s), y_d(s+1) - y_d(s)
        if ua is not None:  # Δu(s-1) = u_cmd(s-1) - u(s-2) + u_applied(s-1) - u_cmd(s-1)
            add(du_prev, ua, cur)
        else:
            mv_cur[:] = mv_du_prev
        mv_du_prev[:] = mv_h0  # Δu(s-1-d), the increment that produced Δy(s)
        n2 = update()  # eqs. (22)-(24)
        if d > 1:
            hist[:-1] = hist[1:]
        if ua is not None:
            sub(cur, u_m1, h_last)
        else:
            h_last[...] = cur  # in flight: [Δu(s-d) .. Δu(s-1)]
        # Δŷ(k+1) = ψ̂1 Δŷ(k) + ψ̂2 Δu(k-d) through the in-flight increments
        dy.dot(neg1, pa)
        mv_dy_prev[:] = mv_dy
        if d == 1:
            h0.dot(neg2, pb)
            add(pa, pb, dy)
            neg(dy, dy)  # Δŷ(s+1), in the Δy slot
            add(in2, dyt, yt)  # ŷ(s+1) = y + Δŷ(s+1); y_d(s+2) = y_d(s+1) + (y_d(s+1) - y_d(s))
        else:
            mv_yt0[:] = mv_in_y
            for k in range(d):
                if k:
                    dy.dot(neg1, pa)
                hist[k].dot(neg2, pb)
                add(pa, pb, dy)
                neg(dy, dy)
                add(yt0, dy, yt0)
            mul(tslot, d_scale, tslot)
            add(in_yd, tslot, yt1)  # y_d(s+1+d), extrapolated linearly
        sub(yt1, yt0, r)
        dy.dot(neg1, pa)
        add(r, pa, e)  # e*(s) = y_d(s+1+d) - ŷ(s+d) - ψ̂1 Δŷ(s+d)
        neg2.dot(e, th_unc)  # -ψ̂2ᵀ e*
        mul(th_unc, nrg, th_unc)
        if n2 != inv_n2 or room_at != steps:  # E = λ + ||ψ̂2||² changed (eq. 23 not frozen)
            inv[()] = 1.0 / (lam + n2)
            inv_n2 = n2
        mul(th_unc, inv, th_unc)  # Θ_unc, eq. (25) with ξ = 0
        maximum(th_unc, lo_b, out=th_qp)
        minimum(th_qp, hi_b, out=th_qp)  # the box QP's solution, eqs. (17)-(18)
        add(base, th_qp, u_m1)  # u(s)
        if near:
            clip(u_m1, u_min, u_max, u_m1)
        sub(u_m1, base, du_prev)  # Θ*(s), the next Δu(s-1)
        mv_prev[:] = mv_in2
        room = margin - rate  # for u(s), the next u(s-1) if no u_applied comes
        room_at = ctrl._steps = steps + 1
        if not near:  # info(): the box of eq. (15) was [Δu_min, Δu_max] for this step
            ctrl._far_at = room_at
        return u_m1.copy()

    return step
