"""FFDL-MFACC's settings beyond the paper's gains, checked, and its QP backend choice.

The options that are not in the paper (input delay, velocity filter, increment dead
band) are checked here once, with the error that names the expected range; the
backend for the QP of eqs. (17)-(20) is picked from the name the caller gives and
whether the envelope couples the joints (:func:`pick_solver`).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np
from numpy.typing import ArrayLike

from exo_hil.control._checks import FloatArray, per_joint
from exo_hil.control.qp import QPSolver, make_qp_solver
from exo_hil.errors import ControlError

__all__ = ["QP_CHOICES", "ChatterOptions", "QPChoice", "check_input_delay", "pick_solver"]

QPChoice = Literal["hildreth", "piqp", "clip", "auto"]
QP_CHOICES = ("hildreth", "piqp", "clip", "auto")


def check_input_delay(input_delay: object) -> int:
    """The known transport delay d of the input, in samples (an int in [0, 10])."""
    if isinstance(input_delay, bool) or not isinstance(input_delay, (int, np.integer)):
        raise ControlError(f"expected input_delay as an int >= 0 (samples), got {input_delay!r}")
    if not 0 <= int(input_delay) <= 10:
        raise ControlError(f"expected 0 <= input_delay <= 10 (samples), got {input_delay}")
    return int(input_delay)


@dataclass(frozen=True)
class ChatterOptions:
    """The velocity filter and the increment dead band, checked (shapes (n,)).

    See :class:`~exo_hil.control.mfacc.FFDLMFACC` for what each one does.
    """

    du_deadband: FloatArray
    velocity_filter: FloatArray
    velocity_filter_order: int
    velocity_filter_scope: Literal["all", "increments"]
    du_deadband_carry: bool

    @classmethod
    def check(
        cls,
        n: int,
        *,
        du_deadband: ArrayLike,
        velocity_filter: ArrayLike,
        velocity_filter_order: int,
        velocity_filter_scope: str,
        du_deadband_carry: object,
    ) -> ChatterOptions:
        """The options for n joints, or a ControlError naming the one out of range."""
        band = per_joint(du_deadband, n, "du_deadband (N·m per sample)")
        if not (np.isfinite(band).all() and (band >= 0).all()):
            raise ControlError(f"expected du_deadband >= 0 (N·m per sample), got {band}")
        alpha = per_joint(velocity_filter, n, "velocity_filter (α)")
        if not ((alpha > 0).all() and (alpha <= 1).all()):
            raise ControlError(f"expected velocity_filter (α) in (0, 1] per joint, got {alpha}")
        if isinstance(velocity_filter_order, bool) or velocity_filter_order not in (1, 2):
            raise ControlError(
                f"expected velocity_filter_order 1 or 2, got {velocity_filter_order!r}"
            )
        if velocity_filter_scope not in ("all", "increments"):
            raise ControlError(
                "expected velocity_filter_scope 'all' or 'increments', got "
                f"{velocity_filter_scope!r}"
            )
        scope: Literal["all", "increments"] = (
            "all" if velocity_filter_scope == "all" else "increments"
        )
        if not isinstance(du_deadband_carry, (bool, np.bool_)):
            raise ControlError(f"expected du_deadband_carry as a bool, got {du_deadband_carry!r}")
        return cls(band, alpha, int(velocity_filter_order), scope, bool(du_deadband_carry))


def pick_solver(
    qp: QPChoice | QPSolver,
    coupled: str,
    *,
    coupled_problem: bool,
    iter_max: int,
    eps0: float,
    polish: bool,
) -> QPSolver | None:
    """The QP backend, or None for the exact closed-form clip of the box problem.

    ``qp``: a backend name or a :class:`~exo_hil.control.qp.QPSolver` used as is;
    ``"auto"`` is the clip for the paper's box problem and ``coupled`` (``"piqp"`` or
    ``"hildreth"``) when the envelope's rows couple the joints (``coupled_problem``).
    ``iter_max``, ``eps0``: Hildreth's Algorithm 1; ``polish``: PIQP's active-set polish.
    """
    if not isinstance(qp, str):
        if not isinstance(qp, QPSolver):
            raise ControlError(f"expected qp as a backend name or a QPSolver, got {qp!r}")
        return qp
    if qp not in QP_CHOICES:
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
    if polish:
        return make_qp_solver("piqp", polish=True)
    # piqp's default tolerances: the result is projected into the hard box and
    # the envelope is soft, so 1e-8 is plenty and saves interior-point iterations
    return make_qp_solver("piqp", eps_abs=1e-8, eps_rel=1e-9, polish=False)
