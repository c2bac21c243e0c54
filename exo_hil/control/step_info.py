"""What one FFDL-MFACC step leaves for logging: :class:`StepInfo`."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from exo_hil.control._checks import FloatArray
from exo_hil.control.protocol import InfoValue, info_value
from exo_hil.control.qp import QPStatus

BoolArray = NDArray[np.bool_]


@dataclass(frozen=True, eq=False)
class StepInfo:
    """Internals of one FFDL-MFACC step, for logging (all arrays are copies).

    Attributes
    ----------
    psi1, psi2 : ndarray, shape (n, n)
        ψ̂1(s), ψ̂2(s) after the update and reset (eqs. 23-24).
    reset_psi1, reset_psi2 : bool
        Whether the reset rule of eq. (24) fired this sample.
    e_star : ndarray, shape (n,), rad/s
        ``y_d(s+1) - y(s) - ψ̂1 Δy(s)``.
    theta_unc : ndarray, shape (n,), N·m
        Unconstrained increment ``-E⁻¹F`` (eq. 25 with ξ = 0).
    theta_qp : ndarray, shape (n,), N·m
        What the backend returned, before projection.
    theta : ndarray, shape (n,), N·m
        Θ*(s) actually applied: ``u(s) - u(s-1)``.
    u : ndarray, shape (n,), N·m
        The command u(s).
    u_lb, u_ub : ndarray, shape (n,), N·m
        The increment box of eq. (15) (may be empty per joint).
    active_lower, active_upper : ndarray of bool, shape (n,)
        Joints whose Θ* sits on u_LB / u_UB.
    empty_box : ndarray of bool, shape (n,)
        Joints whose box was empty (u(s-1) outside [U_min, U_max] by more than one
        step): they moved toward the range at the maximum rate (spec §4).
    backend : str
        ``"clip"``, ``"hildreth"``, ``"piqp"`` or a custom solver's name.
    status : QPStatus
    iterations : int
    box_violation : float, N·m
        Largest violation of the hard box by ``theta_qp`` (before projection).
    envelope_row_violation : float, rad/s
        Largest violation of the soft-envelope rows (slack included) by the backend's
        raw output; 0 without envelope. Hildreth's approximation error shows here.
        Position limits enter as velocity bounds (q_max - q)/T, so v rad/s here on a
        position-bound row means the predicted position misses it by v·T rad.
    envelope_excess : float, rad/s
        Largest amount by which the prediction with the applied Θ* leaves the
        envelope (the slack used, i.e. how soft the envelope was this sample; same
        units as ``envelope_row_violation``).
    """

    psi1: FloatArray
    psi2: FloatArray
    reset_psi1: bool
    reset_psi2: bool
    e_star: FloatArray
    theta_unc: FloatArray
    theta_qp: FloatArray
    theta: FloatArray
    u: FloatArray
    u_lb: FloatArray
    u_ub: FloatArray
    active_lower: BoolArray
    active_upper: BoolArray
    empty_box: BoolArray
    backend: str
    status: QPStatus
    iterations: int
    box_violation: float
    envelope_row_violation: float
    envelope_excess: float

    def as_info(self, controller: str) -> dict[str, InfoValue]:
        """The JSON-able dict of :meth:`FFDLMFACC.info` (which builds the same keys and
        values straight from the controller's buffers, without this copy)."""
        return {
            "controller": controller,
            "backend": self.backend,
            "qp_status": self.status.value,
            "qp_iterations": float(self.iterations),
            "psi1": info_value(self.psi1),
            "psi2": info_value(self.psi2),
            "reset_psi1": float(self.reset_psi1),
            "reset_psi2": float(self.reset_psi2),
            "theta_unc": info_value(self.theta_unc),
            "theta_qp": info_value(self.theta_qp),
            "theta": info_value(self.theta),
            "active_lower": info_value(self.active_lower.astype(float)),
            "active_upper": info_value(self.active_upper.astype(float)),
            "empty_box": info_value(self.empty_box.astype(float)),
            "box_violation": self.box_violation,
            "envelope_row_violation": self.envelope_row_violation,
            "envelope_excess": self.envelope_excess,
        }
