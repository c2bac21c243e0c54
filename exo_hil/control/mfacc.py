"""FFDL-MFACC: the paper's constrained model-free adaptive controller, eqs. (14)-(25).

Per sample s (spec §3-§5):

1. PPJM estimate ψ̂1(s), ψ̂2(s) from Δy(s), Δy(s-1) and the applied Δu(s-1)
   (eqs. 22-24, :class:`~exo_hil.control.estimator.PPJMEstimator`).
2. ``e*(s) = y_d(s+1) - y(s) - ψ̂1 Δy(s)`` and the unconstrained weighted increment
   ``Θ_unc = ρ Γ ψ̂2ᵀ e* / (λ + ||ψ̂2||²)`` (eqs. 14, 25).
3. The QP (eqs. 17-20) ``min ½ΘᵀEΘ + ΘᵀF`` s.t. ``u_LB <= Θ <= u_UB`` (eq. 15)
   with ``E = (λ + ||ψ̂2||²) I`` and ``F = -E Θ_unc``; optionally plus the soft
   patient-safety envelope (spec §7, :mod:`~exo_hil.control.envelope`), which
   first clips y_d(s+1) into the admissible band (reference governor) and adds
   soft rows that couple the joints; the QP is solved only when the clip of
   Θ_unc violates a row (otherwise that clip is the exact optimum).
4. ``u(s) = u(s-1) + Θ*`` with Θ* projected into the hard box (Γ inside the
   optimisation, never applied again: Decision of spec §3).

Beyond the paper (both off by default in this class, i.e. the paper's law; the
runtime's configuration turns them on for realistic drives):

- ``input_delay``: drives that apply a command at the next SYNC add one sample of
  transport delay, so Δy(s) is caused by Δu(s-2), not Δu(s-1). The estimator is fed
  the increment that produced the observed Δy and e* aims one delay ahead through the
  data model (see the parameter).
- ``dead_zone``: a dead zone on the estimator's prediction error (standard robust
  adaptive control), so that velocity quantization noise -- whose difference has
  lag-1 autocorrelation -0.5 and drags ψ̂1, the loop's damping term, toward 0 --
  does not drive eq. (23).

One implementation: the state lives in an :class:`~exo_hil.control.
mfacc_workspace.MFACCWorkspace` and every step runs the in-place kernels of
:mod:`~exo_hil.control.mfacc_kernels`. The checked step (:meth:`FFDLMFACC.step` when
no hot step applies) validates its inputs and handles every backend and empty boxes;
the hot steps (:mod:`~exo_hil.control.mfacc_hot`) run the same kernels without the
checks, for the box problem (with or without a delay) and for the envelope without a
delay. The options beyond the paper and the backend choice are checked in
:mod:`~exo_hil.control.mfacc_options`; :attr:`FFDLMFACC.last` and
:meth:`FFDLMFACC.info` come from :class:`~exo_hil.control.mfacc_report.MFACCReport`.
"""

from __future__ import annotations

import importlib
from math import isfinite
from typing import Any, Literal

import numpy as np
from numpy.typing import ArrayLike

from exo_hil.control._checks import FloatArray, check_n, per_joint, positive, vector
from exo_hil.control.envelope import Envelope, EnvelopeRows
from exo_hil.control.estimator import PPJMEstimator
from exo_hil.control.limits import ActuatorLimits, empty_box_increment, joint_limits
from exo_hil.control.mfacc_hot import HotStep, make_box_step, make_delay_step
from exo_hil.control.mfacc_kernels import (
    box_kernel,
    commit_kernel,
    deadband_kernel,
    delayed_commit_kernel,
    delayed_error_kernel,
    envelope_kernel,
    error_kernel,
    increment_kernel,
    lowpass_kernel,
)
from exo_hil.control.mfacc_options import ChatterOptions, QPChoice, check_input_delay, pick_solver
from exo_hil.control.mfacc_report import MFACCReport
from exo_hil.control.mfacc_workspace import MFACCWorkspace
from exo_hil.control.protocol import InfoValue, Observation
from exo_hil.control.qp import QPSolver, QPStatus
from exo_hil.control.step_info import StepInfo
from exo_hil.errors import ControlError, SolverError

try:  # the clip ufunc itself: np.clip's Python wrapper costs ~3 µs per call
    _clip: Any = importlib.import_module("numpy._core.umath").clip
except (ImportError, AttributeError):  # pragma: no cover - other numpy layouts
    _clip = np.clip

_F64 = np.dtype(np.float64)


class FFDLMFACC:
    """FFDL-MFACC controller with actuator constraints, eqs. (14)-(25).

    Parameters
    ----------
    n : int
        Joints (outputs y = joint velocities in rad/s, inputs u = torques in N·m).
    rho, theta, zeta, lam, b : float
        ρ in (0, 1], ϑ in (0, 2], ζ > 0, λ > 0, reset threshold b >= 0 (paper:
        1, 1, 0.1, 0.6, 1e-5).
    gamma : float or array_like, shape (n,)
        Diagonal of Γ (eq. 14); inside the optimisation (spec §3).
    limits : ActuatorLimits
        The actuator box of eq. (11), for n joints (N·m per sample, N·m).
    psi1_0, psi2_0 : array_like, shape (n, n), optional
        ψ̂1(1), ψ̂2(1); identity by default.
    qp : {"hildreth", "piqp", "clip", "auto"} or QPSolver
        Backend. ``"auto"`` uses the exact closed-form clip when the problem is
        the paper's box problem (no envelope; E is always a multiple of I here) and
        ``coupled_qp`` otherwise. ``"clip"`` is refused with an envelope. A
        :class:`~exo_hil.control.qp.QPSolver` instance is used as is.
    coupled_qp : {"piqp", "hildreth"}
        The backend ``"auto"`` uses when the envelope couples the joints.
    envelope : Envelope, optional
        Soft patient-safety envelope (spec §7); position rows need ``q`` in step.
    hildreth_iter_max, hildreth_eps0 : int, float
        Algorithm 1 settings (paper: 20, 0.01).
    piqp_polish : bool
        Active-set polish of PIQP's interior-point solution (exact vertex, errors
        ~1e-15 instead of ~1e-7, one extra small dense solve per step; off by default
        for speed, the hard box is projected anyway).
    on_qp_failure : {"raise", "clip"}
        What to do when the backend reports infeasible/numerical/error: raise
        :class:`~exo_hil.errors.SolverError`, or fall back to the clipped
        unconstrained increment (reported in ``last.status``).
    u0 : float or array_like, shape (n,)
        u(1) = u(2), N·m (paper: 0). y(1) = y(2) = 0 as in the paper, unless ``y0``.
    input_delay : int
        Known transport delay d >= 0 of the input, in samples, beyond the data
        model's own one sample (not in the paper; 0, the default, is the paper). With
        CANopen-style drives that apply a command at the *next* SYNC (``apply_at =
        "sync"``), the torque sent at s first acts on [s+1, s+2], so d = 1. Then
        (a) the estimator is fed the increment that actually produced Δy(s),
        ``Δu(s-1-d)``, instead of ``Δu(s-1)``; and (b) the control law aims one
        delay ahead: the in-flight increments ``Δu(s-d) .. Δu(s-1)`` are run through
        the data model (``Δŷ(k+1) = ψ̂1 Δŷ(k) + ψ̂2 Δu(k-d)``, a Smith-predictor-like
        step) to ŷ(s+d), Δŷ(s+d), and eq. (25) uses
        ``e*(s) = y_d(s+1+d) - ŷ(s+d) - ψ̂1 Δŷ(s+d)`` with ``y_d(s+1+d)`` linearly
        extrapolated from y_d(s) (the previous ``y_ref_next``) and y_d(s+1).
        QP, Γ, limits: unchanged.
    dead_zone : float or array_like, shape (n,)
        Per-output dead zone on the estimator's prediction error, rad/s (not in the
        paper; 0 = paper); see :class:`~exo_hil.control.estimator.PPJMEstimator`.
    velocity_filter : float or array_like, shape (n,)
        Per-joint smoothing factor α in (0, 1] of a first-order low-pass on the measured velocity
        the law uses, ``y_f(s) = y_f(s-1) + α (y(s) - y_f(s-1))``, ``y_f(1) = y(1)``
        (not in the paper; 1, the default, is no filter: the paper's law, bit for bit).
        With α = 1 - exp(-2π f_c T) it is a cutoff f_c: the drives' velocity noise
        (encoder quantization through their filter) then no longer reaches Δu as a
        sign flip on most samples (docs/reproduction.md, "Gains of the shipped configs").
    du_deadband : float or array_like, shape (n,)
        Per-joint dead band on the applied increment, N·m per sample (not in the paper;
        0, the default, is the paper's law): a Θ*_i with ``|Θ*_i| <`` this is not
        applied (0, clipped back into the box), so that noise-sized increments do not
        flip the sign of Δu; e* keeps the error until it is worth a step. Without a
        delay the checked step runs every sample then (the box hot step has none).
    velocity_filter_order : {1, 2}
        1 (default): the first-order low-pass above; 2: two of them with the same α in
        cascade (critically damped, -40 dB/decade: less noise for the same cutoff).
    velocity_filter_scope : {"all", "increments"}
        Where the law uses the filtered velocity. "all" (default): everywhere. With
        "increments" it is used for Δy (the estimator, eqs. 22-23, the ψ̂1 Δy term and
        the delay's prediction), where a difference of the noisy y amplifies its noise,
        while e*'s level term keeps the measured y(s) (no filter lag in the error).
    du_deadband_carry : bool
        False (default): increments below ``du_deadband`` are dropped. True: they are
        carried and applied once they add up to a band's worth (the sum of the applied
        increments stays within one band of the sum of the requested ones: no bias,
        no error dead zone); see :func:`~exo_hil.control.mfacc_kernels.deadband_kernel`.
    """

    name = "mfacc"

    def __init__(
        self,
        n: int,
        *,
        rho: float = 1.0,
        theta: float = 1.0,
        zeta: float = 0.1,
        lam: float = 0.6,
        b: float = 1e-5,
        gamma: ArrayLike = 1.0,
        limits: ActuatorLimits,
        psi1_0: ArrayLike | None = None,
        psi2_0: ArrayLike | None = None,
        qp: QPChoice | QPSolver = "hildreth",
        coupled_qp: Literal["piqp", "hildreth"] = "piqp",
        envelope: Envelope | None = None,
        hildreth_iter_max: int = 20,
        hildreth_eps0: float = 0.01,
        on_qp_failure: Literal["raise", "clip"] = "raise",
        piqp_polish: bool = False,
        u0: ArrayLike = 0.0,
        y0: ArrayLike = 0.0,
        input_delay: int = 0,
        dead_zone: ArrayLike = 0.0,
        velocity_filter: ArrayLike = 1.0,
        du_deadband: ArrayLike = 0.0,
        velocity_filter_order: int = 1,
        velocity_filter_scope: Literal["all", "increments"] = "all",
        du_deadband_carry: bool = False,
    ) -> None:
        self.n = n = check_n(n)
        self.input_delay = check_input_delay(input_delay)
        chatter = ChatterOptions.check(
            n,
            du_deadband=du_deadband,
            velocity_filter=velocity_filter,
            velocity_filter_order=velocity_filter_order,
            velocity_filter_scope=velocity_filter_scope,
            du_deadband_carry=du_deadband_carry,
        )
        self.du_deadband = chatter.du_deadband
        self.velocity_filter = chatter.velocity_filter
        self.velocity_filter_order = chatter.velocity_filter_order
        self.velocity_filter_scope = chatter.velocity_filter_scope
        self.du_deadband_carry = chatter.du_deadband_carry
        self.rho = positive(rho, "rho (ρ)", upper=1.0, closed=True)
        self.lam = positive(lam, "lam (λ)")
        self.gamma = per_joint(gamma, n, "gamma (Γ diagonal)")
        if (self.gamma <= 0).any():
            raise ControlError(f"expected gamma > 0 per joint, got {self.gamma}")
        self.limits = joint_limits(limits, n)
        self.estimator = PPJMEstimator(
            n, theta=theta, zeta=zeta, b=b, psi1_0=psi1_0, psi2_0=psi2_0, dead_zone=dead_zone
        )
        if on_qp_failure not in ("raise", "clip"):
            raise ControlError(f"expected on_qp_failure 'raise' or 'clip', got {on_qp_failure!r}")
        self.on_qp_failure = on_qp_failure
        self.envelope = envelope
        self._rows = EnvelopeRows(envelope, n) if envelope is not None else None
        if self._rows is not None and self._rows.m == 0:
            self._rows = None
        self._solver = pick_solver(
            qp,
            coupled_qp,
            coupled_problem=self._rows is not None,
            iter_max=hildreth_iter_max,
            eps0=hildreth_eps0,
            polish=bool(piqp_polish),
        )
        self.backend = "clip" if self._solver is None else self._solver.name
        # Hildreth on the box problem ends exactly at the clip (qp.hildreth_box_sweeps):
        # the hot path computes the clip and reports Algorithm 1's sweep count lazily.
        # Below eps0 = 1e-9 round-off could cost extra sweeps: run the solver itself.
        self._box_hildreth = (
            qp == "hildreth" and self._rows is None and float(hildreth_eps0) >= 1e-9
        )
        self._hildreth_settings = (int(hildreth_iter_max), float(hildreth_eps0))
        self._hot: HotStep | None = None
        self._hot_enabled = True
        self._u_init = per_joint(u0, n, "u0 (N·m)")
        self._y_init = per_joint(y0, n, "y0 (rad/s)")
        self._needs_q = self._rows is not None and self._rows.needs_q
        self._shape = (n,)
        est = self.estimator
        self.ws = ws = MFACCWorkspace(est, self.limits, self.input_delay, self._rows)
        self._error = error_kernel(ws, est)
        self._delayed_error = (
            delayed_error_kernel(ws, est, self.input_delay) if self.input_delay else None
        )
        filtering = bool((self.velocity_filter < 1).any())
        self._level = filtering and velocity_filter_scope == "increments"
        self._increment = increment_kernel(
            ws, est, self.lam, -self.rho * self.gamma, level=self._level
        )
        self._box = box_kernel(ws, self.limits)
        self._commit = commit_kernel(ws)
        self._delayed_commit = delayed_commit_kernel(ws, _clip)
        self._deadband = (
            deadband_kernel(ws, self.du_deadband, self.du_deadband_carry)
            if (self.du_deadband > 0).any()
            else None
        )
        self._lowpass = (
            lowpass_kernel(ws, self.velocity_filter, self.velocity_filter_order)
            if filtering
            else None
        )
        self._report = MFACCReport(
            ws, est, self.name, self.backend, self._box_hildreth, self._hildreth_settings
        )
        self.reset()

    def reset(self) -> None:
        """Return to the initial state: ψ̂k(1), y(1) = y0, u(1) = u(2) = u0."""
        self.estimator.reset()
        ws = self.ws
        np.copyto(ws.y_prev, self._y_init)
        np.copyto(ws.u_prev, self._u_init)
        ws.clear_record(self.backend)
        lim = self.limits
        ws.maybe_empty = bool((self._u_init < lim.u_min).any() or (self._u_init > lim.u_max).any())
        self._build_hot()

    def _build_hot(self) -> None:
        """Pick the hot step of :meth:`step` for this configuration (or none)."""
        ws, est, rows, solver = self.ws, self.estimator, self._rows, self._solver
        box = solver is None or self._box_hildreth
        self._envelope = None  # built here: the backend may have been swapped (benchmarks)
        if rows is not None and solver is not None:
            self._envelope = envelope_kernel(ws, est, rows, solver, self.on_qp_failure, _clip)
        self._hot = None
        if not self._hot_enabled:
            return
        checked = self._checked_step
        if self.input_delay:
            if box and rows is None:  # with envelope rows the delay takes the checked step
                self._hot = make_delay_step(
                    ws, est, self.input_delay, self._increment, checked, _clip, self._deadband
                )
        elif self._deadband is not None:
            return  # the box hot step has no dead band: the checked step every sample
        elif box:
            self._hot = make_box_step(ws, est, self._increment, checked, _clip)
        elif rows is not None:
            self._hot = make_box_step(
                ws, est, self._increment, checked, _clip, rows, self._envelope
            )

    @property
    def fast_path(self) -> bool:
        """Whether :meth:`step` may take a hot step (default True).

        False forces the checked step on every sample (the same results, bit for bit;
        for benchmarks and tests). Switching keeps the state.
        """
        return self._hot_enabled

    @fast_path.setter
    def fast_path(self, on: bool) -> None:
        self._hot_enabled = bool(on)
        self._build_hot()

    @property
    def u_prev(self) -> FloatArray:
        """The best-known u(s-1) before the next step (the last command), N·m (copy)."""
        return np.array(self.ws.u_prev)

    def step(
        self,
        y: ArrayLike,
        y_ref_next: ArrayLike,
        *,
        q: ArrayLike | None = None,
        u_applied: ArrayLike | None = None,
    ) -> FloatArray:
        """One control sample: return u(s), shape (n,), N·m (a fresh array).

        Parameters
        ----------
        y : array_like, shape (n,), rad/s
            Measured output y(s) (joint velocities).
        y_ref_next : array_like, shape (n,), rad/s
            y_d(s+1).
        q : array_like, shape (n,), rad, optional
            Joint positions; required when the envelope has range-of-motion limits.
        u_applied : array_like, shape (n,), N·m, optional
            Torque the drives report as applied at s-1; when given, it replaces the
            last command as u(s-1) for both the estimator's Δu(s-1) and the box.

        Raises
        ------
        ControlError
            Wrong shape or non-finite input.
        SolverError
            The QP backend failed and ``on_qp_failure="raise"``.
        """
        if self._lowpass is not None:
            return self._filtered_step(y, y_ref_next, q, u_applied)
        hot = self._hot
        if hot is not None and not self.ws.maybe_empty:
            return hot(y, y_ref_next, q, u_applied)
        return self._checked_step(y, y_ref_next, q, u_applied)

    def update(self, obs: Observation) -> FloatArray:
        """Controller protocol: y = measured joint velocity, y_d(s+1) from ``obs``."""
        if self._lowpass is not None:
            return self._filtered_step(
                obs.dq_rad_s, obs.dq_ref_next_rad_s, obs.q_rad, obs.u_applied_nm
            )
        hot = self._hot  # step() without its keyword layer (one call per cycle)
        if hot is not None and not self.ws.maybe_empty:
            return hot(obs.dq_rad_s, obs.dq_ref_next_rad_s, obs.q_rad, obs.u_applied_nm)
        return self._checked_step(obs.dq_rad_s, obs.dq_ref_next_rad_s, obs.q_rad, obs.u_applied_nm)

    def _filtered_step(
        self,
        y: ArrayLike,
        y_ref_next: ArrayLike,
        q: ArrayLike | None,
        u_applied: ArrayLike | None,
    ) -> FloatArray:
        """:meth:`step` on the low-passed velocity (``velocity_filter``); the filter's
        state advances only when the step succeeds."""
        assert self._lowpass is not None
        filtered, advance = self._lowpass
        yv = vector(y, self.n, "y (rad/s)")
        y_f = filtered(yv)
        if self._level:  # e*'s level term on the measured y (velocity_filter_scope)
            np.subtract(y_f, yv, out=self.ws.level_correction)
        hot = self._hot
        if hot is not None and not self.ws.maybe_empty:
            u = hot(y_f, y_ref_next, q, u_applied)
        else:
            u = self._checked_step(y_f, y_ref_next, q, u_applied)
        advance()
        return u

    def _checked_step(
        self,
        y: ArrayLike,
        y_ref_next: ArrayLike,
        q: ArrayLike | None,
        u_applied: ArrayLike | None,
    ) -> FloatArray:
        """:meth:`step` with every input checked: any backend, empty boxes, first steps."""
        n = self.n
        ws = self.ws
        yv = y if type(y) is np.ndarray and y.dtype is _F64 else np.asarray(y, dtype=_F64)
        yd = (
            y_ref_next
            if type(y_ref_next) is np.ndarray and y_ref_next.dtype is _F64
            else np.asarray(y_ref_next, dtype=_F64)
        )
        # yᵀy + y_dᵀy_d is non-finite iff an entry is NaN/inf (or the squares
        # overflow); the slow path names the culprit.
        if (
            yv.shape != self._shape
            or yd.shape != self._shape
            or not isfinite(yv.dot(yv) + yd.dot(yd))
        ):
            vector(yv, n, "y (rad/s)")
            vector(yd, n, "y_ref_next (rad/s)")
            raise ControlError(f"expected y and y_ref_next with |x| < 1e150, got {yv}, {yd}")
        qv = None
        if q is not None:
            qv = vector(q, n, "q (rad)")
        elif self._needs_q:
            raise ControlError("expected q (rad, shape (n,)) with range-of-motion limits, got None")
        if self._rows is not None:  # the envelope's reference governor
            yd = self._rows.govern(yd, qv)
        ua = None if u_applied is None else vector(u_applied, n, "u_applied (N·m)")
        ws.maybe_empty_now = ws.maybe_empty or ua is not None
        ws.hot_last = False
        ws.sweeps_pending = False
        if self._delayed_error is not None:
            if ws.steps == 0:  # y_d(s) is not known yet: no reference step
                np.copyto(ws.ref_prev, yd)
            ws.inputs[:n] = yv
            ws.inputs[n : 2 * n] = yd
            base = ws.u_base  # u(s) is written over u(s-1): keep u(s-1)
            np.copyto(base, ws.u_prev if ua is None else ua)
            self._increment(self._delayed_error(ua))
            target = ws.ref_ahead
        else:
            if ua is not None:  # du_prev holds u_cmd(s-1) - u(s-2): make it u_applied(s-1) - u(s-2)
                np.add(ws.du_prev, ua, out=ws.du_prev)
                np.subtract(ws.du_prev, ws.u_prev, out=ws.du_prev)
                np.copyto(ws.u_prev, ua)
            base = ws.u_prev
            np.subtract(yv, ws.y_prev, out=ws.dy)
            np.subtract(yd, yv, out=ws.ref_error)
            self._increment(self._error())
            target = yd
        theta = self._solve_increment(base, target, qv)
        if self._deadband is not None and not ws.had_empty:
            self._deadband(theta, ws.box_lower, ws.box_upper)
            if ws.sweeps_pending:  # the box problem: Θ_qp is Θ*, as on the hot step
                np.copyto(ws.theta_qp, theta)
        if ws.had_empty:  # outside the range: the rate limit wins (spec §4)
            u = np.add(base, theta)
            ok = ~ws.empty_joints
            u[ok] = np.clip(u[ok], self.limits.u_min[ok], self.limits.u_max[ok])
            np.subtract(u, base, out=ws.du_prev)
            np.copyto(ws.u_prev, u)
            if not self.input_delay:
                np.copyto(ws.dy_prev, ws.dy)
                np.copyto(ws.y_prev, yv)
        elif self.input_delay:
            self._delayed_commit(base, theta, True)
        else:
            np.copyto(ws.du_prev, theta)
            self._commit(yv)
        ws.maybe_empty = ws.had_empty
        ws.steps += 1
        return ws.u_prev.copy()

    def _solve_increment(
        self, u_prev: FloatArray, y_ref: FloatArray, q: FloatArray | None
    ) -> FloatArray:
        """Θ*(s) into ``ws.theta``: the box of eq. (15), empty boxes, the QP backend.

        ``y_ref`` is the reference the envelope's rows predict against (y_d(s+1), or
        y_d(s+1+d) with a delay).
        """
        ws = self.ws
        if self._box(u_prev) and ws.maybe_empty_now:
            ws.had_empty = True
            self._empty_box_step(u_prev, y_ref, q)
            return ws.theta
        ws.had_empty = False
        ws.empty_joints[:] = False
        if self._solver is None:
            self._clip_increment(ws.box_lower, ws.box_upper)
        else:
            self._solve_qp(y_ref, q)
        return ws.theta

    def _clip_increment(self, lb: FloatArray, ub: FloatArray) -> None:
        """Θ* = the clip of Θ_unc into [lb, ub]: the exact optimum of the box problem."""
        ws = self.ws
        np.maximum(ws.theta_unc, lb, out=ws.theta)
        np.minimum(ws.theta, ub, out=ws.theta)
        ws.status = QPStatus.SOLVED
        ws.iterations = 0
        ws.violations = None
        ws.backend_used = "clip"

    def _empty_box_step(self, u_prev: FloatArray, y_ref: FloatArray, q: FloatArray | None) -> None:
        """Spec §4: empty joints move at the max rate toward the range; the rest
        are solved with those joints fixed (their box collapsed to that move)."""
        ws = self.ws
        empty = ws.empty_joints
        np.less(ws.box_upper, ws.box_lower, out=empty)
        fixed = empty_box_increment(self.limits, u_prev, ws.box_lower, ws.box_upper)
        ws.box_lower[empty] = fixed[empty]
        ws.box_upper[empty] = fixed[empty]
        if self._solver is None:
            self._clip_increment(ws.box_lower, ws.box_upper)
        else:
            self._solve_qp(y_ref, q)
        ws.theta[empty] = fixed[empty]

    def _solve_qp(self, y_ref: FloatArray, q: FloatArray | None) -> None:
        """Pose eqs. (17)-(18) (plus envelope rows) and call the backend."""
        assert self._solver is not None
        ws = self.ws
        lb, ub, theta = ws.box_lower, ws.box_upper, ws.theta
        ws.backend_used = self._solver.name
        if self._envelope is not None:
            np.maximum(ws.theta_unc, lb, out=theta)
            np.minimum(theta, ub, out=theta)
            self._envelope(theta, y_ref, q, True)
            return
        if self._box_hildreth:
            # Hildreth's Algorithm 1 on the box problem ends exactly at the clip
            # (qp.hildreth_box_sweeps proves it): take the clip; its sweep count is
            # computed from Θ_unc and Θ_qp when a report asks
            np.maximum(ws.theta_unc, lb, out=theta)
            np.minimum(theta, ub, out=theta)
            np.copyto(ws.theta_qp, theta)
            ws.sweeps_pending = True
            ws.violations = None  # the clip lies in the box (lb <= ub): no violation
            return
        n = self.n
        np.negative(ws.theta_unc, out=ws.qp_linear[:n])  # F / E = -Θ_unc
        res = self._solver.solve(
            ws.qp_hessian,
            ws.qp_linear,
            ws.no_rows,
            ws.no_row_bounds,
            x_lb=ws.x_lower,
            x_ub=ws.x_upper,
        )
        ws.status = res.status
        ws.iterations = res.iterations
        if not res.status.usable:
            if self.on_qp_failure == "raise":
                raise SolverError(
                    f"QP backend {self._solver.name!r} returned status {res.status.value} "
                    f"after {res.iterations} iterations; expected solved or max_iter"
                )
            np.maximum(ws.theta_unc, lb, out=theta)
            np.minimum(theta, ub, out=theta)
            np.copyto(ws.theta_qp, theta)
            ws.violations = None
            return
        x = res.x
        np.copyto(ws.theta_qp, x[:n])
        _clip(x[:n], lb, ub, theta)
        ws.violations = (x, lb, ub, ws.no_rows, ws.no_row_bounds, False)

    @property
    def last(self) -> StepInfo:
        """Internals of the last step (copies); before any step, the initial state."""
        return self._report.last()

    def info(self) -> dict[str, InfoValue]:
        """JSON-able internals of the last step (the keys and values of :attr:`last`)."""
        return self._report.info()
