"""Slotine-Li adaptive sliding-mode controller (paper ref. [38]; spec §8b).

    q̃ = q - q_d,   q̇_r = q̇_d - Λ q̃,   q̈_r = q̈_d - Λ q̃̇,   s̄ = q̃̇ + Λ q̃
    τ = Y(q, q̇, q̇_r, q̈_r) â - K_D s̄,       â(s+1) = â(s) - T Γ_a⁻¹ Yᵀ s̄

(the adaptation law integrated by forward Euler with the sample period T). The
regressor comes from a *nominal* rigid-body model (:mod:`.rigid_body`); only its
kinematics are trusted, the inertial parameters are what â adapts from.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike

from exo_hil.control._checks import FloatArray, per_joint, positive, vector
from exo_hil.control.limits import ActuatorLimits, joint_limits, project_command
from exo_hil.control.protocol import Observation, info_value
from exo_hil.control.regressor_jit import CompiledRegressor
from exo_hil.control.rigid_body import RobotModel
from exo_hil.errors import ControlError


class ASMC:
    """Adaptive sliding-mode controller on a nominal :class:`RobotModel`.

    Parameters
    ----------
    model : RobotModel
        Nominal model (kinematics + initial parameter guess â(0)).
    lam : float or array_like, shape (n,)
        Λ diagonal, 1/s (paper: 2).
    k_d : float or array_like, shape (n,)
        K_D diagonal, N·m·s/rad (paper: 5).
    gamma_a : float or array_like, shape (10 n,)
        Γ_a diagonal (paper: 20).
    period_s : float
        Sample period T, s.
    limits : ActuatorLimits
        The actuator box of eq. (11), for n joints (N·m per sample, N·m).
    """

    name = "asmc"

    def __init__(
        self,
        model: RobotModel,
        *,
        lam: ArrayLike = 2.0,
        k_d: ArrayLike = 5.0,
        gamma_a: ArrayLike = 20.0,
        period_s: float = 0.001,
        limits: ActuatorLimits,
    ) -> None:
        if not isinstance(model, RobotModel):
            raise ControlError(f"expected a RobotModel for ASMC, got {type(model).__name__}")
        self.model = model
        self.n = n = model.n
        self.lam = per_joint(lam, n, "lam (Λ diagonal, 1/s)")
        self.k_d = per_joint(k_d, n, "k_d (K_D diagonal, N·m·s/rad)")
        ga = per_joint(gamma_a, 10 * n, "gamma_a (Γ_a diagonal)")
        if (self.lam <= 0).any() or (self.k_d <= 0).any() or (ga <= 0).any():
            raise ControlError("expected lam, k_d and gamma_a > 0")
        self._gain = positive(period_s, "period_s (s)") / ga  # T Γ_a⁻¹
        self._regressor = CompiledRegressor(model)  # rigid_body.regressor, compiled
        self.limits = joint_limits(limits, n)
        self.reset()

    def reset(self) -> None:
        """Back to â = nominal parameters and u = 0."""
        self.a_hat = self.model.param_vector
        self._u = np.zeros(self.n)
        self._s = np.zeros(self.n)
        self._tau_raw = np.zeros(self.n)

    def step(
        self,
        q: ArrayLike,
        dq: ArrayLike,
        q_ref: ArrayLike,
        dq_ref: ArrayLike,
        ddq_ref: ArrayLike,
        *,
        u_applied: ArrayLike | None = None,
    ) -> FloatArray:
        """Return τ(s), shape (n,), N·m, from the measured and reference joint states."""
        n = self.n
        qv = vector(q, n, "q (rad)")
        dqv = vector(dq, n, "dq (rad/s)")
        qd = vector(q_ref, n, "q_ref (rad)")
        dqd = vector(dq_ref, n, "dq_ref (rad/s)")
        ddqd = vector(ddq_ref, n, "ddq_ref (rad/s²)")
        if u_applied is not None:
            self._u = vector(u_applied, n, "u_applied (N·m)").copy()
        e = qv - qd
        de = dqv - dqd
        dqr = dqd - self.lam * e
        ddqr = ddqd - self.lam * de
        s = de + self.lam * e
        y = self._regressor(qv, dqv, dqr, ddqr)
        tau = y @ self.a_hat - self.k_d * s
        self.a_hat = self.a_hat - self._gain * (y.T @ s)
        u = project_command(self.limits, self._u, tau)
        self._tau_raw = tau
        self._s = s
        self._u = u.copy()
        return u

    def update(self, obs: Observation) -> FloatArray:
        """Controller protocol."""
        return self.step(
            obs.q_rad,
            obs.dq_rad_s,
            obs.q_ref_rad,
            obs.dq_ref_rad_s,
            obs.ddq_ref_rad_s2,
            u_applied=obs.u_applied_nm,
        )

    def info(self) -> dict[str, float | list[float] | str]:
        """JSON-able internals of the last step."""
        return {
            "controller": self.name,
            "sliding": info_value(self._s),
            "tau_unclipped": info_value(self._tau_raw),
            "a_hat": info_value(self.a_hat),
        }
