"""Patient-safety envelope on the one-step prediction (beyond the paper; spec §7).

With the data model as a predictor, ``ŷ(s+1) = ŷ0 + ψ̂2 Θ`` where
``ŷ0 = y(s) + ψ̂1 Δy(s)``, and ``q̂(s+1) = q(s) + T ŷ(s+1)``. Velocity limits
``y_min <= ŷ(s+1) <= y_max`` and range-of-motion limits ``q_min <= q̂(s+1) <= q_max``
are linear in Θ and couple the joints through ψ̂2. They are made soft: each joint j
with an envelope row gets one slack σ_j (rad/s; position rows are divided by T so
that all rows are in rad/s), and every row of joint j reads ``a_rowᵀ Θ - σ_j <= h``.
The QP cost adds ``½ penalty ||σ||²``; with a purely quadratic penalty and σ free,
σ >= 0 holds at the optimum automatically, so no bound rows are needed and the QP
stays feasible whatever the prediction. The actuator box stays hard.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from exo_hil.control._checks import FloatArray, per_joint
from exo_hil.errors import ControlError


@dataclass(frozen=True)
class Envelope:
    """Soft joint-velocity and range-of-motion limits on the one-step prediction.

    Parameters
    ----------
    velocity_min, velocity_max : float or sequence of float, rad/s
        Joint-velocity limits; ±inf (the defaults) disables a side.
    position_min, position_max : float or sequence of float, rad
        Range-of-motion limits; ±inf disables a side. Needs ``q`` at every step.
    period_s : float
        Sample period T in s (1 ms in the paper).
    penalty : float
        Quadratic weight on the slack (per (rad/s)²), relative to the QP's
        ``E = λ + ||ψ̂2||²`` per (N·m)²; larger means harder.
    position_gain_per_s : float, optional
        α in 1/s: the range-of-motion rows bound the predicted velocity by
        ``α (q_max - q)`` and ``α (q_min - q)``. None (default) means α = 1/T, the
        exact one-step condition ``q_min <= q + T ŷ(s+1) <= q_max`` of spec §7.
        A smaller α (a discrete barrier: the distance to the limit may shrink by at
        most a fraction αT per sample) asks for bounded velocities near and beyond
        the limit; with rate-limited torques the one-step form (α = 1/T) demands
        returns within one sample that the drive cannot deliver, and was seen to
        wind the loop up (see tools/bench_control.py).
    """

    velocity_min: float | tuple[float, ...] = -math.inf
    velocity_max: float | tuple[float, ...] = math.inf
    position_min: float | tuple[float, ...] = -math.inf
    position_max: float | tuple[float, ...] = math.inf
    period_s: float = 0.001
    penalty: float = 1e5
    position_gain_per_s: float | None = None

    def __post_init__(self) -> None:
        g = self.position_gain_per_s
        if g is not None and not (math.isfinite(g) and 0 < g <= 1.0 / self.period_s):
            raise ControlError(
                f"expected envelope position_gain_per_s in (0, 1/period_s], got {g!r}"
            )
        if not (math.isfinite(self.period_s) and self.period_s > 0):
            raise ControlError(f"expected envelope period_s > 0 (s), got {self.period_s!r}")
        if not (math.isfinite(self.penalty) and self.penalty > 0):
            raise ControlError(f"expected envelope penalty > 0, got {self.penalty!r}")


class EnvelopeRows:
    """Constraint rows of an :class:`Envelope` for n joints, with reused buffers.

    Velocity and position limits of joint j act on the same linear form
    ``(ψ̂2 Θ)_j``: the position limits become velocity bounds ``α (q_max - q)`` and
    ``α (q_min - q)`` (α = 1/T by default, see :class:`Envelope`), so per joint the
    tighter of the two gives one upper and one lower row (at most 2n rows, each with
    joint j's slack):

        (ψ̂2)_j Θ - σ_j <= min(y_max, α (q_max - q))_j - ŷ0_j
       -(ψ̂2)_j Θ - σ_j <= ŷ0_j - max(y_min, α (q_min - q))_j

    Attributes
    ----------
    m : int
        Number of rows (joints with a finite upper side plus those with a finite
        lower side).
    n_slack : int
        Number of slack variables (joints that have at least one row).
    needs_q : bool
        True if there are range-of-motion limits.
    """

    def __init__(self, env: Envelope, n: int) -> None:
        self.env = env
        self.n = n
        ymin = per_joint(env.velocity_min, n, "envelope velocity_min (rad/s)", allow_inf=True)
        ymax = per_joint(env.velocity_max, n, "envelope velocity_max (rad/s)", allow_inf=True)
        qmin = per_joint(env.position_min, n, "envelope position_min (rad)", allow_inf=True)
        qmax = per_joint(env.position_max, n, "envelope position_max (rad)", allow_inf=True)
        if (ymin >= ymax).any() or (qmin >= qmax).any():
            raise ControlError(
                "expected envelope min < max per joint, got "
                f"velocity [{ymin}, {ymax}] rad/s, position [{qmin}, {qmax}] rad"
            )
        gain = env.position_gain_per_s
        self._inv_t = 1.0 / float(env.period_s) if gain is None else float(gain)
        self._ymin, self._ymax, self._qmin, self._qmax = ymin, ymax, qmin, qmax
        self.needs_q = bool(np.isfinite(qmin).any() or np.isfinite(qmax).any())
        up = np.flatnonzero(np.isfinite(ymax) | np.isfinite(qmax))
        lo = np.flatnonzero(np.isfinite(ymin) | np.isfinite(qmin))
        self._up = up
        self._lo = lo
        self._nu = len(up)
        self._full = len(up) == n and len(lo) == n
        self.m = len(up) + len(lo)
        joints = np.concatenate([up, lo])
        self._joints = joints
        self._neg_signs_col = np.concatenate([-np.ones(len(up)), np.ones(len(lo))]).reshape(-1, 1)
        slack_joints = sorted(set(joints.tolist()))
        self.n_slack = len(slack_joints)
        col = {j: k for k, j in enumerate(slack_joints)}
        self.slack_cols = np.array([n + col[j] for j in joints.tolist()], dtype=np.intp)
        self._take = np.empty((n, self.m))
        self._zu = np.array(ymax)
        self._zl = np.array(ymin)
        self._tmp = np.empty(n)

    def bounds(self, q: FloatArray | None) -> tuple[FloatArray, FloatArray]:
        """Velocity-equivalent bounds (lower, upper) per joint, rad/s (buffers)."""
        zu, zl = self._zu, self._zl
        if self.needs_q:
            assert q is not None
            tmp = self._tmp
            np.subtract(self._qmax, q, out=tmp)
            tmp *= self._inv_t
            np.minimum(self._ymax, tmp, out=zu)
            np.subtract(self._qmin, q, out=tmp)
            tmp *= self._inv_t
            np.maximum(self._ymin, tmp, out=zl)
        return zl, zu

    def fill(
        self,
        G: FloatArray,
        h: FloatArray,
        neg_psi2_t: FloatArray,
        y0: FloatArray,
        q: FloatArray | None,
    ) -> None:
        """Write the Θ-columns of G (m, nx) and h (m,) for this sample in place.

        ``neg_psi2_t`` is -ψ̂2ᵀ (n, n); ``y0`` is ŷ0 (n,) rad/s; ``q`` (n,) rad. The
        slack columns of G are constant and set once by the caller.
        """
        n = self.n
        zl, zu = self.bounds(q)
        if self._full:  # every joint has both sides: no gathers
            np.negative(neg_psi2_t.T, out=G[:n, :n])  # rows of ψ̂2
            np.copyto(G[n:, :n], neg_psi2_t.T)
            np.subtract(zu, y0, out=h[:n])
            np.subtract(y0, zl, out=h[n:])
            return
        take = self._take
        np.take(neg_psi2_t, self._joints, axis=1, out=take)  # columns = -rows of ψ̂2
        np.multiply(take.T, self._neg_signs_col, out=G[:, :n])
        nu = self._nu
        np.subtract(zu[self._up], y0[self._up], out=h[:nu])
        np.subtract(y0[self._lo], zl[self._lo], out=h[nu:])

    def set_slack_columns(self, G: FloatArray) -> None:
        """Write the constant -1 entries of the slack columns of G."""
        G[np.arange(self.m), self.slack_cols] = -1.0
