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

Hot path: with the paper's box problem (backend clip/auto, or hildreth, whose
Algorithm 1 provably ends at the clip there: :func:`~exo_hil.control.qp.
hildreth_box_sweeps`), or an envelope, and no ``u_applied`` and a non-empty box,
the step runs as one closure (:mod:`~exo_hil.control._fastpath`) with the same
arithmetic; with ``input_delay`` and the box problem, a second closure
(:func:`~exo_hil.control._fastpath.make_delay_step`) also takes ``u_applied`` and
is bit-identical to the general path. Other steps (envelope with a delay, PIQP
without an envelope, empty boxes) take the general path below. :meth:`FFDLMFACC.info`
reads the internals straight from the controller's buffers.
"""

from __future__ import annotations

import importlib
from math import isfinite
from operator import ge, le, sub
from typing import Any, Literal

import numpy as np
from numpy.typing import ArrayLike

from exo_hil.control._checks import FloatArray, check_n, per_joint, positive, vector
from exo_hil.control._fastpath import FastStep, make_box_step, make_delay_step, make_rows_step
from exo_hil.control.envelope import Envelope, EnvelopeRows
from exo_hil.control.estimator import PPJMEstimator
from exo_hil.control.limits import ActuatorLimits, empty_box_increment
from exo_hil.control.protocol import InfoValue, Observation
from exo_hil.control.qp import (
    QPSolver,
    QPStatus,
    hildreth_box_sweeps,
    hildreth_box_sweeps_list,
    make_qp_solver,
)
from exo_hil.control.step_info import StepInfo
from exo_hil.errors import ControlError, SolverError

try:  # the clip ufunc itself: np.clip's Python wrapper costs ~3 µs per call
    _clip: Any = importlib.import_module("numpy._core.umath").clip
except (ImportError, AttributeError):  # pragma: no cover - other numpy layouts
    _clip = np.clip

_F64 = np.dtype(np.float64)
QPChoice = Literal["hildreth", "piqp", "clip", "auto"]
_ACTIVE_TOL = 1e-12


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
    du_min, du_max, u_min, u_max : float or array_like, shape (n,)
        Actuator limits of eq. (11): N·m per sample and N·m.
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
    """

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
        du_min: ArrayLike,
        du_max: ArrayLike,
        u_min: ArrayLike,
        u_max: ArrayLike,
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
    ) -> None:
        self.n = n = check_n(n)
        if isinstance(input_delay, bool) or not isinstance(input_delay, (int, np.integer)):
            raise ControlError(
                f"expected input_delay as an int >= 0 (samples), got {input_delay!r}"
            )
        if not 0 <= int(input_delay) <= 10:
            raise ControlError(f"expected 0 <= input_delay <= 10 (samples), got {input_delay}")
        self.input_delay = int(input_delay)
        self.rho = positive(rho, "rho (ρ)", upper=1.0, closed=True)
        self.lam = positive(lam, "lam (λ)")
        self.gamma = per_joint(gamma, n, "gamma (Γ diagonal)")
        if (self.gamma <= 0).any():
            raise ControlError(f"expected gamma > 0 per joint, got {self.gamma}")
        self.limits = ActuatorLimits.build(
            n, du_min=du_min, du_max=du_max, u_min=u_min, u_max=u_max
        )
        self.estimator = PPJMEstimator(
            n, theta=theta, zeta=zeta, b=b, psi1_0=psi1_0, psi2_0=psi2_0, dead_zone=dead_zone
        )
        if on_qp_failure not in ("raise", "clip"):
            raise ControlError(f"expected on_qp_failure 'raise' or 'clip', got {on_qp_failure!r}")
        self.on_qp_failure = on_qp_failure
        self.envelope = envelope
        self._piqp_polish = bool(piqp_polish)
        self._rows = EnvelopeRows(envelope, n) if envelope is not None else None
        if self._rows is not None and self._rows.m == 0:
            self._rows = None
        self._solver = self._pick_solver(qp, coupled_qp, hildreth_iter_max, hildreth_eps0)
        self.backend = "clip" if self._solver is None else self._solver.name
        # Hildreth on the box problem ends exactly at the clip (qp.hildreth_box_sweeps):
        # the hot path computes the clip and reports Algorithm 1's sweep count lazily.
        # Below eps0 = 1e-9 round-off could cost extra sweeps: run the solver itself.
        self._box_hildreth = (
            qp == "hildreth" and self._rows is None and float(hildreth_eps0) >= 1e-9
        )
        self._hildreth_settings = (int(hildreth_iter_max), float(hildreth_eps0))
        self._fast: FastStep | None = None
        self._fast_enabled = True
        self._u_init = per_joint(u0, n, "u0 (N·m)")
        self._y_init = per_joint(y0, n, "y0 (rad/s)")
        self._neg_rho_gamma = -self.rho * self.gamma
        self._alloc()
        self.reset()

    def _pick_solver(
        self, qp: QPChoice | QPSolver, coupled: str, iter_max: int, eps0: float
    ) -> QPSolver | None:
        coupled_problem = self._rows is not None
        if not isinstance(qp, str):
            if not isinstance(qp, QPSolver):
                raise ControlError(f"expected qp as a backend name or a QPSolver, got {qp!r}")
            return qp
        if qp not in ("hildreth", "piqp", "clip", "auto"):
            raise ControlError(f"expected qp in ('hildreth', 'piqp', 'clip', 'auto'), got {qp!r}")
        if coupled not in ("piqp", "hildreth"):
            raise ControlError(f"expected coupled_qp 'piqp' or 'hildreth', got {coupled!r}")
        if qp == "clip" and coupled_problem:
            raise ControlError(
                "qp='clip' solves only the paper's box problem; with an envelope use "
                "'piqp', 'hildreth' or 'auto'"
            )
        name: str = qp
        if qp == "auto":
            name = coupled if coupled_problem else "clip"
        if name == "clip":
            return None
        if name == "hildreth":
            return make_qp_solver("hildreth", iter_max=iter_max, eps0=eps0)
        if self._piqp_polish:
            return make_qp_solver("piqp", polish=True)
        # piqp's default tolerances: the result is projected into the hard box and
        # the envelope is soft, so 1e-8 is plenty and saves interior-point iterations
        return make_qp_solver("piqp", eps_abs=1e-8, eps_rel=1e-9, polish=False)

    def _alloc(self) -> None:
        n = self.n
        self._prev = np.zeros(2 * n)  # [y(s-1); y_d(s)]: one copy updates both
        self._y_prev = self._prev[:n]
        self._u_m1 = np.zeros(n)  # best-known u(s-1)
        self._shape = (n,)
        est = self.estimator
        self._dy = est.dy
        self._dy_prev = est.dy_prev
        self._du_prev = est.du_prev
        self._neg_psi2_t = est.neg_psi2_t
        self._r = est.r
        self._z = est.z
        self._a = est.a
        self._u_box = np.vstack([self.limits.u_min, self.limits.u_max])  # (2, n)
        self._amp = np.empty((2, n))  # [U_min - u(s-1); U_max - u(s-1)]
        self._amp_lo = self._amp[0]
        self._amp_hi = self._amp[1]
        lim = self.limits
        self._u_min, self._u_max = lim.u_min, lim.u_max
        self._du_min, self._du_max = lim.du_min, lim.du_max
        self._needs_q = self._rows is not None and self._rows.needs_q
        self._e = np.empty(n)
        d = self.input_delay
        self._du_hist = np.zeros((d, n))  # [Δu(s-1-d) .. Δu(s-2)] at the start of step s
        self._du_cur = np.zeros(n)
        self._yd_prev = self._prev[n:]  # y_d(s) = the previous y_ref_next
        self._inp = np.zeros(3 * n)  # delay hot path: [y | y_d(s+1) | q]
        self._yt = np.empty(2 * n)  # delay hot path: [ŷ(s+d) | y_d(s+1+d)]
        self._pa = np.empty(n)
        self._pb = np.empty(n)
        self._base = np.empty(n)  # delay hot path: u(s-1) when it is our own command
        self._inv_e = np.zeros(())
        self._th_unc = np.empty(n)
        self._th_qp = np.empty(n)
        self._th = np.empty(n)
        self._u = np.empty(n)
        self._bb = np.empty(n, dtype=bool)
        self._empty = np.zeros(n, dtype=bool)
        ns = self._rows.n_slack if self._rows is not None else 0
        m = self._rows.m if self._rows is not None else 0
        nx = n + ns
        self._nx = nx
        # The QP is posed divided by E = λ + ||ψ̂2||² (same minimiser): P = diag(I,
        # penalty·I) is then constant and q = [-Θ_unc; 0]; the envelope penalty is
        # thereby relative to E, as Envelope documents.
        self._P = np.zeros((nx, nx), order="F")
        for k in range(n):
            self._P[k, k] = 1.0
        if self._rows is not None:
            pen = self._rows.env.penalty
            for k in range(n, nx):
                self._P[k, k] = pen
        self._qv = np.zeros(nx)
        self._xlb = np.full(nx, -np.inf)
        self._xub = np.full(nx, np.inf)
        self._lb = self._xlb[:n]  # u_LB of eq. (15), written in place each step
        self._ub = self._xub[:n]
        self._G = np.zeros((m, nx), order="F")
        self._hv = np.zeros(m)
        if self._rows is not None:
            self._rows.set_slack_columns(self._G)
        self._G_theta = self._G[:, :n]
        self._y0 = np.empty(n)
        self._x_clip = np.zeros(nx)
        self._p_slack = np.zeros(ns)
        self._slack_diag = (np.arange(n, nx), np.arange(n, nx))
        self._g_box = np.zeros((0, nx), order="F")
        self._h_box = np.zeros(0)
        # info(): ψ̂1, ψ̂2 (row-major) = -(-Ψᵀ blocks)ᵀ, negated into one buffer
        self._psi_src = est.a[: 2 * n].reshape(2, n, n).transpose(0, 2, 1)
        self._psi_buf = np.empty((2, n, n))
        self._psi_flat = self._psi_buf.reshape(-1)
        self._psi_version = -1
        self._psi_list: list[float] = []
        self._lim_lists = (
            lim.du_min.tolist(),
            lim.du_max.tolist(),
            lim.u_min.tolist(),
            lim.u_max.tolist(),
        )
        # info(): with every u(s-1) in (lo_cap, hi_cap) no amplitude limit reaches the
        # box of eq. (15): it is [Δu_min, Δu_max] (a round-off guard on either side)
        guard = 1e-9 * (1.0 + float(np.max(np.abs(np.concatenate([lim.u_min, lim.u_max])))))
        self._flag_consts = (
            (lim.du_min + _ACTIVE_TOL).tolist(),
            (lim.du_max - _ACTIVE_TOL).tolist(),
            max((lim.u_min - lim.du_min).tolist()) + guard,
            min((lim.u_max - lim.du_max).tolist()) - guard,
        )

    def reset(self) -> None:
        """Return to the initial state: ψ̂k(1), y(1) = y0, u(1) = u(2) = u0."""
        self.estimator.reset()
        np.copyto(self._y_prev, self._y_init)
        np.copyto(self._u_m1, self._u_init)
        self._du_hist[:] = 0.0
        self._steps = 0
        self._status = QPStatus.SOLVED
        self._iters = 0
        self._lazy_sweeps = False  # (iters, status) = Algorithm 1's count from Θ_unc, Θ_qp
        self._far_at = -1  # the delay hot path's `_steps` after a step far from U_min/U_max
        self._viol_src: (
            tuple[FloatArray, FloatArray, FloatArray, FloatArray, FloatArray, bool] | None
        ) = None
        self._maybe_empty_now = True
        self._backend_used = self.backend
        self._empty[:] = False
        self._had_empty = False
        lim = self.limits
        self._maybe_empty = bool(
            (self._u_init < lim.u_min).any() or (self._u_init > lim.u_max).any()
        )
        self._fast_last = False
        self._build_fast()

    def _build_fast(self) -> None:
        """Pick the hot path of :meth:`step` for this configuration (or none)."""
        rows = self._rows
        box = self._solver is None or self._box_hildreth
        self._fast = None
        if not self._fast_enabled:
            return
        if self.input_delay:
            if box and rows is None:  # with envelope rows the delay runs the general path
                self._fast = make_delay_step(self, _clip)
        elif box:
            self._fast = make_box_step(self, _clip)
        elif rows is not None:
            rows_step = make_rows_step(self, _clip)
            self._fast = make_box_step(self, _clip, rows.govern, rows_step, rows.needs_q)

    @property
    def fast_path(self) -> bool:
        """Whether :meth:`step` may take the fused hot path (default True).

        False forces the general path on every step (the same results, bit for bit
        with a delay; for benchmarks and tests). Switching keeps the state.
        """
        return self._fast_enabled

    @fast_path.setter
    def fast_path(self, on: bool) -> None:
        self._fast_enabled = bool(on)
        self._build_fast()

    @property
    def u_prev(self) -> FloatArray:
        """The best-known u(s-1) before the next step (the last command), N·m (copy)."""
        return np.array(self._u_m1)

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
        fast = self._fast
        if fast is not None and not self._maybe_empty:
            return fast(y, y_ref_next, q, u_applied)
        return self._step_general(y, y_ref_next, q, u_applied)

    def _step_general(
        self,
        y: ArrayLike,
        y_ref_next: ArrayLike,
        q: ArrayLike | None,
        u_applied: ArrayLike | None,
    ) -> FloatArray:
        """The general path of :meth:`step` (any backend, empty boxes)."""
        n = self.n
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
        est = self.estimator
        u_m1 = self._u_m1
        du_prev = self._du_prev
        maybe_empty = self._maybe_empty
        if u_applied is not None:
            ua = vector(u_applied, n, "u_applied (N·m)")
            # du_prev holds u_cmd(s-1) - u(s-2); make it u_applied(s-1) - u(s-2)
            np.add(du_prev, ua, out=du_prev)
            np.subtract(du_prev, u_m1, out=du_prev)
            np.copyto(u_m1, ua)
            maybe_empty = True
        dy = self._dy
        np.subtract(yv, self._y_prev, out=dy)
        e = self._e
        if self.input_delay:
            yd = self._delayed_update(yv, yd, dy)
        else:
            est.update_in_place()
            np.subtract(yd, yv, out=self._r)
            self._z.dot(self._a, out=e)  # e*(s) = y_d(s+1) - y(s) - ψ̂1 Δy(s)
        th_unc = self._th_unc
        self._neg_psi2_t.dot(e, out=th_unc)  # -ψ̂2ᵀ e*
        np.multiply(th_unc, self._neg_rho_gamma, out=th_unc)
        e_scale = self.lam + est.norm2_sq
        inv = self._inv_e
        inv[()] = 1.0 / e_scale
        np.multiply(th_unc, inv, out=th_unc)  # Θ_unc = -E⁻¹F, eq. (25) with ξ = 0
        np.copyto(self._y_prev, yv)
        self._fast_last = False
        self._maybe_empty_now = maybe_empty
        u = self._general_step(e_scale, yd, e, qv)
        np.copyto(self._dy_prev, dy)
        np.subtract(u, u_m1, out=du_prev)  # Θ*(s), the next Δu(s-1)
        np.copyto(u_m1, u)
        self._maybe_empty = self._had_empty
        self._steps += 1
        return u

    def _delayed_update(self, yv: FloatArray, yd: FloatArray, dy: FloatArray) -> FloatArray:
        """Estimator and e*(s) with the input delay d (see ``input_delay``).

        On entry ``du_prev`` holds Δu(s-1) (applied) and ``_du_hist`` the d older
        increments [Δu(s-1-d) .. Δu(s-2)]. The estimator is fed Δu(s-1-d); afterwards
        ``_du_hist`` holds the in-flight increments [Δu(s-d) .. Δu(s-1)], ``du_prev``
        Δu(s-1) again, and ``_e`` the delay-compensated e*(s). Returns the target
        y_d(s+1+d) (for the envelope's prediction rows).
        """
        est = self.estimator
        du_prev = self._du_prev
        hist = self._du_hist
        cur = self._du_cur
        np.copyto(cur, du_prev)
        np.copyto(du_prev, hist[0])  # the increment that produced Δy(s)
        est.update_in_place()
        hist[:-1] = hist[1:]
        hist[-1] = cur
        np.copyto(du_prev, cur)
        # predict through the in-flight increments: Δŷ(k+1) = ψ̂1 Δŷ(k) + ψ̂2 Δu(k-d)
        neg1, neg2 = est.neg_psi1_t, est.neg_psi2_t  # -ψ̂1ᵀ, -ψ̂2ᵀ: x·(-ψ̂ᵀ) = -ψ̂x
        y_hat = yv.copy()
        dy_hat = dy.copy()
        for k in range(self.input_delay):
            dy_hat = -(dy_hat.dot(neg1) + hist[k].dot(neg2))
            y_hat += dy_hat
        # y_d(s+1+d) extrapolated linearly from y_d(s) and y_d(s+1)
        yd_prev = self._yd_prev if self._steps > 0 else yd
        target = yd + self.input_delay * (yd - yd_prev)
        np.copyto(self._yd_prev, yd)
        np.subtract(target, y_hat, out=self._r)
        # e* = y_d(s+1+d) - ŷ(s+d) - ψ̂1 Δŷ(s+d)
        np.add(self._r, dy_hat.dot(neg1), out=self._e)
        return target

    def _general_step(
        self, e_scale: float, yd: FloatArray, e: FloatArray, q: FloatArray | None
    ) -> FloatArray:
        """Increment box of eq. (15), empty-box handling, QP backend; returns u(s)."""
        lim = self.limits
        u_m1 = self._u_m1
        lb = self._lb
        ub = self._ub
        self._lazy_sweeps = False
        np.subtract(lim.u_min, u_m1, out=lb)
        np.maximum(lb, lim.du_min, out=lb)
        np.subtract(lim.u_max, u_m1, out=ub)
        np.minimum(ub, lim.du_max, out=ub)
        th = self._th
        # The box can only be empty when u(s-1) came from outside (u_applied, u0) or
        # the last step was itself an empty-box step.
        if self._maybe_empty_now and np.less(ub, lb, out=self._bb).any():
            self._had_empty = True
            self._empty_box_step(e_scale, yd, e, q)
        else:
            self._had_empty = False
            self._empty[:] = False
            if self._solver is None:
                np.maximum(self._th_unc, lb, out=th)
                np.minimum(th, ub, out=th)
                self._record_clip()
            else:
                self._qp_step(e_scale, yd, e, q)
        u = np.add(u_m1, th)
        if self._had_empty:  # outside the range: the rate limit wins (spec §4)
            ok = ~self._empty
            u[ok] = np.clip(u[ok], lim.u_min[ok], lim.u_max[ok])
        else:  # round-off only: Θ* is already in the box
            _clip(u, lim.u_min, lim.u_max, out=u)
        return u

    def _record_clip(self) -> None:
        self._status = QPStatus.SOLVED
        self._iters = 0
        self._viol_src = None
        self._backend_used = "clip"

    def _empty_box_step(
        self, e_scale: float, yd: FloatArray, e: FloatArray, q: FloatArray | None
    ) -> None:
        """Spec §4: empty joints move at the max rate toward the range; the rest
        are solved with those joints fixed (their box collapsed to that move)."""
        lim = self.limits
        empty = self._empty
        np.copyto(empty, self._bb)
        fixed = empty_box_increment(lim, self._u_m1, self._lb, self._ub)
        lb = self._lb.copy()
        ub = self._ub.copy()
        lb[empty] = fixed[empty]
        ub[empty] = fixed[empty]
        th = self._th
        if self._solver is None:
            np.minimum(np.maximum(self._th_unc, lb), ub, out=th)
            self._record_clip()
        else:
            self._qp_step(e_scale, yd, e, q, lb=lb, ub=ub)
        th[empty] = fixed[empty]

    def _qp_step(
        self,
        e_scale: float,
        yd: FloatArray,
        e: FloatArray,
        q: FloatArray | None,
        *,
        lb: FloatArray | None = None,
        ub: FloatArray | None = None,
    ) -> None:
        """Pose eqs. (17)-(18) (plus envelope rows) and call the backend."""
        assert self._solver is not None
        n = self.n
        if lb is None or ub is None:
            lb, ub = self._lb, self._ub  # views of the bound vectors: already in place
        else:  # empty-box step: some joints fixed
            self._xlb[:n] = lb
            self._xub[:n] = ub
        qv = self._qv
        np.negative(self._th_unc, out=qv[:n])  # F / E = -Θ_unc
        rows = self._rows
        if rows is not None:
            y0 = yd - e  # ŷ0 = y + ψ̂1 Δy = y_d(s+1) - e*
            rows.fill(self._G, self._hv, self._neg_psi2_t, y0, q)
            G, hv = self._G, self._hv
            th = self._th
            np.maximum(self._th_unc, lb, out=th)
            np.minimum(th, ub, out=th)
            # The clip of Θ_unc minimises the Θ part of the cost over the box and σ = 0
            # the slack part; if it satisfies every row with σ = 0 it is the exact
            # optimum: no solve (and the step equals the no-envelope step).
            if (self._G_theta.dot(th) <= hv).all():
                self._x_clip[:n] = th
                np.copyto(self._th_qp, th)
                self._status = QPStatus.SOLVED
                self._iters = 0
                self._backend_used = self._solver.name
                self._viol_src = (self._x_clip, lb, ub, G, hv, True)
                return
            rows.slack_weights(self._neg_psi2_t, self._p_slack)
            self._P[self._slack_diag] = self._p_slack
        elif self._box_hildreth:
            # Hildreth's Algorithm 1 on the box problem ends exactly at the clip
            # (qp.hildreth_box_sweeps proves it): take the clip; its sweep count is
            # computed from Θ_unc and Θ_qp when `last` or info() asks
            th = self._th
            np.maximum(self._th_unc, lb, out=th)
            np.minimum(th, ub, out=th)
            np.copyto(self._th_qp, th)
            self._lazy_sweeps = True
            self._backend_used = self._solver.name
            self._viol_src = None  # the clip lies in the box (lb <= ub): no violation
            return
        else:
            G, hv = self._g_box, self._h_box
        res = self._solver.solve(self._P, qv, G, hv, x_lb=self._xlb, x_ub=self._xub)
        self._status = res.status
        self._iters = res.iterations
        self._backend_used = self._solver.name
        th = self._th
        if not res.status.usable:
            if self.on_qp_failure == "raise":
                raise SolverError(
                    f"QP backend {self._solver.name!r} returned status {res.status.value} "
                    f"after {res.iterations} iterations; expected solved or max_iter"
                )
            np.minimum(np.maximum(self._th_unc, lb), ub, out=th)
            np.copyto(self._th_qp, th)
            self._viol_src = None
            return
        x = res.x
        xt = x[:n]
        np.copyto(self._th_qp, xt)
        _clip(xt, lb, ub, out=th)
        # violations are computed lazily by `last` from these (untouched until the
        # next step): no reductions in the control step
        self._viol_src = (x, lb, ub, G, hv, rows is not None)

    def _outcome(self, ok: bool, th: FloatArray) -> tuple[str, bool, QPStatus, int]:
        """(backend, theta_qp is Θ*, status, iterations) of the last step; ``th`` = Θ*(s)."""
        if self._fast_last and ok:  # the box/envelope hot path without a delay
            status, iters = QPStatus.SOLVED, 0
            if self._box_hildreth:  # Algorithm 1's own count on this box problem
                iters, status = hildreth_box_sweeps(self._th_unc, th, *self._hildreth_settings)
            return self.backend, True, status, iters
        backend = self._backend_used
        status, iters = self._status, self._iters
        if self._lazy_sweeps:  # Hildreth on the box problem, general or delay hot path
            iters, status = hildreth_box_sweeps(self._th_unc, self._th_qp, *self._hildreth_settings)
        return backend, backend == "clip", status, iters

    @property
    def last(self) -> StepInfo:
        """Internals of the last step (copies); before any step, the initial state."""
        n = self.n
        ok = self._steps > 0 or self._fast_last
        est = self.estimator
        zeros = np.zeros(n)
        u = self._u_m1.copy()
        th = est.du_prev.copy() if ok else zeros
        u_prev = u - th
        lim = self.limits
        lb = np.maximum(lim.du_min, lim.u_min - u_prev)
        ub = np.minimum(lim.du_max, lim.u_max - u_prev)
        backend, clip, status, iters = self._outcome(ok, th)
        fast = self._fast_last and ok
        viol = self._violations() if ok and not fast else (0.0, 0.0, 0.0)
        return StepInfo(
            psi1=est.psi1,
            psi2=est.psi2,
            reset_psi1=est.reset1 and ok,
            reset_psi2=est.reset2 and ok,
            e_star=self._e.copy() if ok else zeros,
            theta_unc=self._th_unc.copy() if ok else zeros,
            theta_qp=(th if clip else self._th_qp).copy() if ok else zeros,
            theta=th,
            u=u,
            u_lb=lb,
            u_ub=ub,
            active_lower=(th <= lb + _ACTIVE_TOL) & ok,
            active_upper=(th >= ub - _ACTIVE_TOL) & ok,
            empty_box=self._empty.copy() if self._had_empty else np.zeros(n, dtype=bool),
            backend=backend,
            status=status,
            iterations=iters,
            box_violation=viol[0],
            envelope_row_violation=viol[1],
            envelope_excess=viol[2],
        )

    def _violations(self) -> tuple[float, float, float]:
        """(box violation, envelope-row violation, envelope excess) of the last QP."""
        src = self._viol_src
        if src is None:
            return 0.0, 0.0, 0.0
        x, lb, ub, G, hv, has_rows = src
        n = self.n
        xt = x[:n]
        box = max(0.0, float((lb - xt).max()), float((xt - ub).max()))
        if not has_rows:
            return box, 0.0, 0.0
        th = self._du_prev  # the applied Θ*(s)
        row = max(0.0, float((G @ x - hv).max()))
        excess = max(0.0, float((G[:, :n] @ th - hv).max()))
        return box, row, excess

    name = "mfacc"

    def update(self, obs: Observation) -> FloatArray:
        """Controller protocol: y = measured joint velocity, y_d(s+1) from ``obs``."""
        fast = self._fast  # step() without its keyword layer (one call per cycle)
        if fast is not None and not self._maybe_empty:
            return fast(obs.dq_rad_s, obs.dq_ref_next_rad_s, obs.q_rad, obs.u_applied_nm)
        return self._step_general(obs.dq_rad_s, obs.dq_ref_next_rad_s, obs.q_rad, obs.u_applied_nm)

    def info(self) -> dict[str, InfoValue]:
        """JSON-able internals of the last step (see :class:`StepInfo`).

        The same keys and values as built from :attr:`last`, read straight from the
        controller's buffers as lists (no StepInfo, no array copies): ψ̂1, ψ̂2 are
        re-read only when the estimator changed them (its ``version``); Algorithm 1's
        sweep count comes from :func:`~exo_hil.control.qp.hildreth_box_sweeps_list`;
        the active flags recompute the box of eq. (15) from ``u(s) - Θ*(s)`` as
        :attr:`last` does, in scalar arithmetic, or, when no joint is within one
        step of U_min/U_max (so that box is the rate box), compare Θ* with
        ``Δu_min + 1e-12`` / ``Δu_max - 1e-12`` directly.
        """
        n = self.n
        ok = self._steps > 0 or self._fast_last
        est = self.estimator
        if est.version != self._psi_version:
            np.negative(self._psi_src, out=self._psi_buf)
            self._psi_list = self._psi_flat.tolist()
            self._psi_version = est.version
        psi = self._psi_list
        nn = n * n
        if ok:
            th = est.du_prev.tolist()
            unc = self._th_unc.tolist()
            if self._fast_last:  # the box/envelope hot path without a delay
                backend, th_qp = self.backend, th[:]
                status, iters = QPStatus.SOLVED, 0
                if self._box_hildreth:
                    iters, status = hildreth_box_sweeps_list(unc, th, *self._hildreth_settings)
                viol = (0.0, 0.0, 0.0)
            else:
                backend = self._backend_used
                th_qp = th[:] if backend == "clip" else self._th_qp.tolist()
                status, iters = self._status, self._iters
                if self._lazy_sweeps:
                    iters, status = hildreth_box_sweeps_list(unc, th_qp, *self._hildreth_settings)
                viol = self._violations()
            lower, upper = self._active_flags(th)
        else:
            backend, _, status, iters = self._outcome(False, self._th_unc)
            th, th_qp, unc, lower, upper = ([0.0] * n for _ in range(5))
            viol = (0.0, 0.0, 0.0)
        empty = self._empty.astype(float).tolist() if self._had_empty else [0.0] * n
        return {
            "controller": self.name,
            "backend": backend,
            "qp_status": status.value,
            "qp_iterations": float(iters),
            "psi1": psi[:nn],
            "psi2": psi[nn:],
            "reset_psi1": float(est.reset1 and ok),
            "reset_psi2": float(est.reset2 and ok),
            "theta_unc": unc,
            "theta_qp": th_qp,
            "theta": th,
            "active_lower": lower,
            "active_upper": upper,
            "empty_box": empty,
            "box_violation": viol[0],
            "envelope_row_violation": viol[1],
            "envelope_excess": viol[2],
        }

    def _active_flags(self, th: list[float]) -> tuple[list[float], list[float]]:
        """``active_lower``, ``active_upper`` of :attr:`last` as floats, from Θ*(s).

        When u(s) - Θ*(s) (the u(s-1) that :attr:`last` reconstructs) is more than one
        step from U_min/U_max for every joint, its box is [Δu_min, Δu_max] exactly;
        the delay hot path records that its u(s-1) was (``_far_at``), and u(s) - Θ*
        differs from it by round-off only, far below the guard.
        """
        lo_tol, hi_tol, lo_cap, hi_cap = self._flag_consts
        if self._far_at != self._steps:
            ul = self._u_m1.tolist()
            up = list(map(sub, ul, th))
            if not (lo_cap < min(up) and max(up) < hi_cap):
                return self._active_flags_near(th, ul)
        return list(map(float, map(le, th, lo_tol))), list(map(float, map(ge, th, hi_tol)))

    def _active_flags_near(
        self, th: list[float], ul: list[float]
    ) -> tuple[list[float], list[float]]:
        """:meth:`_active_flags` near U_min/U_max: eq. (15) per joint, as :attr:`last`."""
        du_min, du_max, u_min, u_max = self._lim_lists
        tol = _ACTIVE_TOL
        lower: list[float] = []
        upper: list[float] = []
        for t, u, dlo, dhi, ulo, uhi in zip(th, ul, du_min, du_max, u_min, u_max, strict=True):
            up = u - t  # u(s-1) as `last` reconstructs it
            lo = ulo - up
            hi = uhi - up
            lower.append(1.0 if t <= (lo if lo > dlo else dlo) + tol else 0.0)
            upper.append(1.0 if t >= (hi if hi < dhi else dhi) - tol else 0.0)
        return lower, upper
