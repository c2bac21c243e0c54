"""FFDL-MFACC's in-place kernels: the law's steps, each on preallocated buffers.

Each kernel is a closure over one controller's :class:`~exo_hil.control.
mfacc_workspace.MFACCWorkspace` (at n = 5 one numpy call on a small array costs
~0.7 µs and an attribute look-up ~30-50 ns, so every buffer, ufunc and constant is
bound once). The checked step of :class:`~exo_hil.control.mfacc.FFDLMFACC` (input
checks, any QP backend, empty boxes) and the hot steps of
:mod:`~exo_hil.control.mfacc_hot` call the same kernels in the same order, so they
give bit-identical commands and state
(``tests/control/test_fastpath.py``, ``tests/control/test_delay_fastpath.py``):

- :func:`error_kernel`: eqs. (22)-(24) and e*(s) = y_d(s+1) - y(s) - ψ̂1 Δy(s);
- :func:`delayed_error_kernel`: the same with input-delay compensation (the
  estimator fed Δu(s-1-d), the in-flight increments run through the data model);
- :func:`increment_kernel`: Θ_unc of eq. (25) from e*(s);
- :func:`box_kernel`: the increment box of eq. (15) for a given u(s-1);
- :func:`envelope_kernel`: the soft envelope's QP when the clip of Θ_unc violates
  a row (spec §7);
- :func:`commit_kernel` / :func:`delayed_commit_kernel`: u(s) and the next Δu(s-1).

ufuncs get their output positionally (keyword parsing costs ~0.4 µs a call), except
maximum/minimum (numpy 2 warns there).
"""

from __future__ import annotations

import operator
from collections.abc import Callable
from typing import Any

import numpy as np

from exo_hil.control._checks import FloatArray
from exo_hil.control.envelope import EnvelopeRows
from exo_hil.control.estimator import PPJMEstimator
from exo_hil.control.limits import ActuatorLimits
from exo_hil.control.mfacc_workspace import MFACCWorkspace
from exo_hil.control.qp import QPSolver, QPStatus
from exo_hil.errors import SolverError


def error_kernel(ws: MFACCWorkspace, est: PPJMEstimator) -> Callable[[], float]:
    """Eqs. (22)-(24), then e*(s) into ``ws.e_star``; returns ||ψ̂2(s)||².

    The caller has written Δy(s) into ``ws.dy`` and y_d(s+1) - y(s) into
    ``ws.ref_error``.
    """
    update = est.kernel()
    z, a, e = est.z, est.a, ws.e_star

    def error() -> float:
        n2 = update()
        z.dot(a, e)  # e*(s) = y_d(s+1) - y(s) - ψ̂1 Δy(s)
        return n2

    return error


def delayed_error_kernel(
    ws: MFACCWorkspace, est: PPJMEstimator, delay: int
) -> Callable[[FloatArray | None], float]:
    """Eqs. (22)-(24) and e*(s) with d = ``delay`` >= 1 samples of input delay.

    The caller has written y(s), y_d(s+1) into ``ws.inputs`` (``ws.past`` holds
    y(s-1), y_d(s)). The argument is the reported u_applied(s-1) or None (then
    ``ws.u_prev``, our command, is u(s-1)). The estimator is fed Δu(s-1-d), the
    increment that produced Δy(s); the in-flight increments Δu(s-d) .. Δu(s-1) go
    through the data model (``Δŷ(k+1) = ψ̂1 Δŷ(k) + ψ̂2 Δu(k-d)``) to ŷ(s+d); y_d(s+1+d)
    is extrapolated linearly; ``e* = y_d(s+1+d) - ŷ(s+d) - ψ̂1 Δŷ(s+d)``. Afterwards
    ``ws.past`` holds y(s), y_d(s+1), ``ws.dy`` Δŷ(s+d) (scratch), ``ws.dy_prev``
    Δy(s), ``ws.ref_ahead`` y_d(s+1+d). Returns ||ψ̂2(s)||².
    """
    n = ws.n
    d = delay
    update = est.kernel()
    dy, dy_prev, du_prev, r, e = ws.dy, ws.dy_prev, ws.du_prev, ws.ref_error, ws.e_star
    dyt = ws.dy_and_ref_step  # [Δy(s); y_d(s+1) - y_d(s)]
    ref_step = dyt[n:]
    neg1, neg2 = est.neg_psi1_t, est.neg_psi2_t  # -ψ̂1ᵀ, -ψ̂2ᵀ: x·(-ψ̂ᵀ) = -ψ̂x
    hist, latest, u_prev = ws.du_in_flight, ws.du_latest, ws.u_prev
    oldest, newest = hist[0], hist[-1]
    inputs = ws.inputs
    in2, in_y, in_ref = inputs[: 2 * n], inputs[:n], inputs[n : 2 * n]
    past, pred = ws.past, ws.prediction
    y_ahead, ref_ahead = ws.y_ahead, ws.ref_ahead
    pa, pb = ws.psi1_product, ws.psi2_product
    d_scale = np.array(float(d))
    sub, mul, add, neg = np.subtract, np.multiply, np.add, np.negative
    # buffer-to-buffer copies through memoryviews: a memcpy without numpy's dispatch
    mv_du_prev, mv_oldest, mv_latest = du_prev.data, oldest.data, latest.data
    mv_dy_prev, mv_dy, mv_past, mv_in2 = dy_prev.data, dy.data, past.data, in2.data
    mv_y_ahead, mv_in_y = y_ahead.data, in_y.data

    def delayed_error(ua: FloatArray | None) -> float:
        sub(in2, past, dyt)  # Δy(s), y_d(s+1) - y_d(s)
        if ua is not None:  # Δu(s-1) = u_cmd(s-1) - u(s-2) + u_applied(s-1) - u_cmd(s-1)
            add(du_prev, ua, latest)
        else:
            mv_latest[:] = mv_du_prev
        mv_du_prev[:] = mv_oldest  # Δu(s-1-d), the increment that produced Δy(s)
        n2 = update()  # eqs. (22)-(24)
        if d > 1:
            hist[:-1] = hist[1:]
        if ua is not None:
            sub(latest, u_prev, newest)
        else:
            newest[...] = latest  # in flight: [Δu(s-d) .. Δu(s-1)]
        dy.dot(neg1, pa)
        mv_dy_prev[:] = mv_dy
        if d == 1:
            oldest.dot(neg2, pb)
            add(pa, pb, dy)
            neg(dy, dy)  # Δŷ(s+1), in the Δy slot
            add(in2, dyt, pred)  # ŷ(s+1) = y + Δŷ(s+1); y_d(s+2) = y_d(s+1) + step
        else:
            mv_y_ahead[:] = mv_in_y
            for k in range(d):
                if k:
                    dy.dot(neg1, pa)
                hist[k].dot(neg2, pb)
                add(pa, pb, dy)
                neg(dy, dy)
                add(y_ahead, dy, y_ahead)
            mul(ref_step, d_scale, ref_step)
            add(in_ref, ref_step, ref_ahead)  # y_d(s+1+d), extrapolated linearly
        sub(ref_ahead, y_ahead, r)
        dy.dot(neg1, pa)
        add(r, pa, e)  # e*(s) = y_d(s+1+d) - ŷ(s+d) - ψ̂1 Δŷ(s+d)
        mv_past[:] = mv_in2
        return n2

    return delayed_error


def increment_kernel(
    ws: MFACCWorkspace,
    est: PPJMEstimator,
    lam: float,
    neg_rho_gamma: FloatArray,
    level: bool = False,
) -> Callable[[float], None]:
    """Θ_unc = ρ Γ ψ̂2ᵀ e* / (λ + ||ψ̂2||²) (eq. 25 with ξ = 0) into ``ws.theta_unc``.

    ``level``: first add ``ws.level_correction`` to e* (``velocity_filter_scope =
    "increments"``: the caller writes y_f(s) - y(s) there, so that e*'s level term,
    which enters e* with coefficient -1 with or without a delay, is the measured y
    while Δy, the estimator and the prediction use the filtered one).
    """
    neg_psi2_t, e, th_unc, inv = est.neg_psi2_t, ws.e_star, ws.theta_unc, ws.inv_scale
    corr = ws.level_correction
    mul, add = np.multiply, np.add

    def increment(n2: float) -> None:
        neg_psi2_t.dot(e, th_unc)  # -ψ̂2ᵀ e*
        mul(th_unc, neg_rho_gamma, th_unc)
        inv[()] = 1.0 / (lam + n2)
        mul(th_unc, inv, th_unc)

    def level_increment(n2: float) -> None:
        add(e, corr, e)
        increment(n2)

    return level_increment if level else increment


def box_kernel(ws: MFACCWorkspace, limits: ActuatorLimits) -> Callable[[FloatArray], bool]:
    """Eq. (15) for u(s-1) = the argument into ``ws.box_lower``/``box_upper``.

    ``u_LB = max(U_min - u(s-1), Δu_min)``, ``u_UB = min(U_max - u(s-1), Δu_max)``;
    returns True if some joint's box is empty (u_LB > u_UB, spec §4).
    """
    u_range, room = ws.u_range, ws.range_room
    room_lo, room_hi = room[0], room[1]
    lb, ub = ws.box_lower, ws.box_upper
    du_min, du_max = limits.du_min, limits.du_max
    sub, maximum, minimum, lt = np.subtract, np.maximum, np.minimum, operator.lt

    def box(u_prev: FloatArray) -> bool:
        sub(u_range, u_prev, room)
        maximum(room_lo, du_min, out=lb)
        minimum(room_hi, du_max, out=ub)
        return any(map(lt, ub.tolist(), lb.tolist()))

    return box


def envelope_kernel(
    ws: MFACCWorkspace,
    est: PPJMEstimator,
    rows: EnvelopeRows,
    solver: QPSolver,
    on_failure: str,
    clip: Any,
) -> Callable[[FloatArray, FloatArray, FloatArray | None, bool], None]:
    """The soft envelope (spec §7) on the clip of Θ_unc held in ``theta``.

    ``envelope(theta, y_ref, q, bounds_ready)``: the clip is kept if it satisfies
    every row with zero slack (then it is the exact optimum of the soft QP); else the
    QP is solved (``bounds_ready``: ``ws.box_lower``/``box_upper`` already hold this
    step's box, otherwise eq. (15) is computed from ``ws.u_prev``) and its solution,
    projected into the hard box, replaces ``theta``. Records the outcome in ``ws``.
    """
    n = ws.n
    npt, e, th_unc, th_qp = est.neg_psi2_t, ws.e_star, ws.theta_unc, ws.theta_qp
    G, hv, P, qv = ws.rows, ws.row_bounds, ws.qp_hessian, ws.qp_linear
    lb, ub, x_lb, x_ub = ws.box_lower, ws.box_upper, ws.x_lower, ws.x_upper
    weights, diagonal = ws.slack_weights, ws.slack_diagonal
    inactive, fill = rows.inactive, rows.fill
    box = box_kernel(ws, ws.limits)
    name = solver.name

    def envelope(theta: FloatArray, y_ref: FloatArray, q: FloatArray | None, ready: bool) -> None:
        ws.backend_used = name
        if inactive(theta, y_ref, e, npt, q):
            ws.status = QPStatus.SOLVED
            ws.iterations = 0
            ws.violations = None  # box, rows and excess are all exactly 0
            th_qp[...] = theta
            return
        fill(G, hv, npt, rows.y0, q, bounds_ready=True)
        if not ready:
            box(ws.u_prev)
        np.negative(th_unc, out=qv[:n])  # F / E = -Θ_unc
        rows.slack_weights(npt, weights)
        P[diagonal] = weights
        res = solver.solve(P, qv, G, hv, x_lb=x_lb, x_ub=x_ub)
        ws.status = res.status
        ws.iterations = res.iterations
        if not res.status.usable:
            if on_failure == "raise":
                raise SolverError(
                    f"QP backend {name!r} returned status {res.status.value} "
                    f"after {res.iterations} iterations; expected solved or max_iter"
                )
            th_qp[...] = theta  # fall back to the clip
            ws.violations = None
            return
        x = res.x
        th_qp[...] = x[:n]
        clip(x[:n], lb, ub, theta)
        # violations are computed lazily by the reports from these (untouched until
        # the next step): no reductions in the control step
        ws.violations = (x, lb, ub, G, hv, True)

    return envelope


def commit_kernel(ws: MFACCWorkspace) -> Callable[[FloatArray], None]:
    """Without a delay: Θ*(s) (in ``ws.du_prev``, the next Δu(s-1)) gives u(s) =
    u(s-1) + Θ*(s) in ``ws.u_prev``; y(s) (the argument) and Δy(s) become the past."""
    dy, dy_prev, y_prev, u_prev, du_prev = ws.dy, ws.dy_prev, ws.y_prev, ws.u_prev, ws.du_prev
    add = np.add
    mv_dy_prev, mv_dy = dy_prev.data, dy.data

    def commit(y: FloatArray) -> None:
        mv_dy_prev[:] = mv_dy
        y_prev[...] = y
        add(u_prev, du_prev, u_prev)

    return commit


def delayed_commit_kernel(
    ws: MFACCWorkspace, clip: Any
) -> Callable[[FloatArray, FloatArray, bool], None]:
    """With a delay: ``commit(u_base, theta, near)`` writes u(s) = u(s-1) + Θ*(s) into
    ``ws.u_prev`` (into [U_min, U_max] when ``near`` a limit: round-off only, Θ* is in
    the box) and the next Δu(s-1) = u(s) - u(s-1)."""
    u_prev, du_prev = ws.u_prev, ws.du_prev
    u_min, u_max = ws.limits.u_min, ws.limits.u_max
    add, sub = np.add, np.subtract

    def commit(base: FloatArray, theta: FloatArray, near: bool) -> None:
        add(base, theta, u_prev)
        if near:
            clip(u_prev, u_min, u_max, u_prev)
        sub(u_prev, base, du_prev)

    return commit


def lowpass_kernel(
    ws: MFACCWorkspace, alpha: FloatArray, order: int = 1
) -> tuple[Callable[[FloatArray], FloatArray], Callable[[], None]]:
    """The low-pass on the measured velocity: ``(filtered, advance)``.

    Order 1: ``filtered(y)`` returns y_f(s) = y_f(s-1) + α (y(s) - y_f(s-1)) (y_f(1) =
    y(1)) in ``ws.y_filter_next`` without changing the state; ``advance()`` makes it
    y_f(s-1) of the next step (called once the step has succeeded). Order 2: two such
    stages with the same α in cascade (a critically damped second-order low-pass,
    -40 dB/decade above the cutoff; its first stage in ``ws.y_stage``/``y_stage_next``).
    """
    state, nxt = ws.y_filtered, ws.y_filter_next
    stage, stage_nxt = ws.y_stage, ws.y_stage_next
    scale = np.array(alpha, dtype=np.float64)  # per joint
    sub, mul, add = np.subtract, np.multiply, np.add
    second = order == 2

    def filtered(y: FloatArray) -> FloatArray:
        if ws.filter_primed:
            src = y
            if second:
                sub(y, stage, stage_nxt)
                mul(stage_nxt, scale, stage_nxt)
                add(stage, stage_nxt, stage_nxt)
                src = stage_nxt
            sub(src, state, nxt)
            mul(nxt, scale, nxt)
            add(state, nxt, nxt)
        else:
            nxt[...] = y
            stage_nxt[...] = y
        return nxt

    def advance() -> None:
        state[...] = nxt
        if second:
            stage[...] = stage_nxt
        ws.filter_primed = True

    return filtered, advance


def deadband_kernel(
    ws: MFACCWorkspace, width: FloatArray, carry: bool = False
) -> Callable[[FloatArray, FloatArray, FloatArray], None]:
    """The increment dead band: ``deadband(theta, lb, ub)``, in place.

    Without ``carry``: the entries of Θ* with ``|Θ*_i| < width_i`` are set to 0, then
    Θ* is clipped back into [lb, ub] (so that a box without 0, u(s-1) outside [U_min,
    U_max], keeps its bound); the increments below the band are lost (e* has to grow
    until the law asks for a step of the band's size).

    With ``carry``: the sub-band increments are kept in ``ws.deadband_carry`` (c) and
    applied once they add up to a step: ``a = c + Θ*``; where ``|a_i| >= width_i`` the
    applied increment is ``a_i`` clipped into [lb_i, ub_i], elsewhere 0 (into the box);
    ``c = a - applied``, held in [-width, width]. While the box holds 0 (every sample
    of a session inside its range), |c| < width without that bound: the sum of the
    applied increments tracks the sum of the requested Θ* within one band, no bias.
    """
    mag, keep = ws.deadband_magnitude, ws.deadband_keep
    acc, kept = ws.deadband_sum, ws.deadband_carry
    neg_width = np.negative(width)
    absolute, ge, mul = np.absolute, np.greater_equal, np.multiply
    add, sub = np.add, np.subtract
    maximum, minimum = np.maximum, np.minimum

    def deadband(theta: FloatArray, lb: FloatArray, ub: FloatArray) -> None:
        absolute(theta, mag)
        ge(mag, width, keep)
        mul(theta, keep, theta)
        maximum(theta, lb, out=theta)
        minimum(theta, ub, out=theta)

    def carried(theta: FloatArray, lb: FloatArray, ub: FloatArray) -> None:
        add(kept, theta, acc)
        absolute(acc, mag)
        ge(mag, width, keep)
        mul(acc, keep, theta)
        maximum(theta, lb, out=theta)
        minimum(theta, ub, out=theta)
        sub(acc, theta, kept)
        maximum(kept, neg_width, out=kept)
        minimum(kept, width, out=kept)

    return carried if carry else deadband
