"""Patient-safety envelope: a reference governor plus soft QP rows (beyond the paper; spec §7).

Two layers, both driven by the same limits:

1. **Reference governor** (the primary mechanism). Before the control law, the
   desired velocity is clipped into the admissible band

       y_d'(s+1) = clip( clip(y_d(s+1), α (q_min - q), α (q_max - q)), y_min, y_max )

   (the velocity limits win if the two disagree). Near a range-of-motion limit the
   reference is bounded by α times the distance to it, so the joint approaches the
   limit exponentially (time constant 1/α) instead of running into it; the paper's
   control law, whose gain is well-behaved whatever ψ̂2, then tracks a reference that
   is inside the envelope.
2. **Soft QP rows** (a backstop). The one-step prediction of spec §7,
   ``ŷ(s+1) = ŷ0 + ψ̂2 Θ`` with ``ŷ0 = y(s) + ψ̂1 Δy(s)`` and
   ``q̂(s+1) = q(s) + T ŷ(s+1)``, must stay in the envelope widened by a tolerance
   band: ``y_min - tol_v <= ŷ(s+1) <= y_max + tol_v`` and
   ``q_min - tol_q <= q̂(s+1) <= q_max + tol_q``. The rows are linear in Θ, couple the
   joints through ψ̂2 and are soft: joint j's rows share one slack σ_j (rad/s;
   position rows are divided by T) with the cost ``½ penalty_j σ_j²``. The actuator
   box stays hard. While the governed loop tracks within the band, the rows are
   inactive and the step equals the no-envelope step (the QP is skipped: the clip
   of Θ_unc satisfies every row, so it is the exact optimum).

Why (measured with ``tests/control/test_envelope_closed_loop.py`` on inertia +
gravity + damping plants, T = 1 ms, |Δu| <= 0.02 N·m/sample): with the rows alone
(the previous design) the loop went unstable after a few seconds. The rows make
the QP a one-step *deadbeat* law on the prediction, Θ = (limit - ŷ0)/ψ̂2, whose gain
is 1/ψ̂2: with ψ̂2(1) = I it is ~100x too weak (the limits were overshot), and once
the envelope's own action excites the estimator, ψ̂2 falls towards T·M⁻¹ (~0.003 to
0.017) and the gain grows by two orders of magnitude; with the rate limit the
deadbeat saturates into a growing bang-bang oscillation. A one-step horizon also
cannot see that braking takes many samples under the rate limit. Tried and
rejected: barrier-shaped rows (the prediction may close a fraction κ of the distance
per sample, with the acceleration corrected by a fraction μ): still an estimator-
gain law, still unstable. The governor keeps the estimator out of the safety loop;
the rows only act when tracking misses the envelope by more than the band, where
maximal braking is what is wanted.

Tolerances measured on those plants (20 s, the paper's gains and references,
velocity limits at 80 % of each reference peak, a window the reference leaves at
40 % of the run; PIQP backend): velocity above the limit <= 0.014 rad/s (n = 5;
0.001 rad/s at n = 3) from t = 0 -- no start-up excuse is needed because ψ̂2 is not
used for enforcement; position outside the window <= 1e-4 rad; with a 0.5 s
external push of up to 1 N·m beyond q_max while held there, <= 0.006 rad (inside
the rows' band). The tests assert 0.02 rad/s and 0.005 rad (0.02 rad for the push).
α must stay well below the bandwidth of the velocity loop (whose gain
Γψ̂2/(λ + ||ψ̂2||²) shrinks as ψ̂2 converges): on those plants α = 1/s (the default)
is stable under the push, α = 2/s is stable on the references but not under the
push, α = 5/s and 20/s are not stable at all. What the rows cannot give: a
guarantee when they are active for long (they are still a deadbeat law on ψ̂2).

The slack penalty of joint j is ``penalty / ||(ψ̂2)_j||²``: a violated row is then
enforced to the fraction ``1/(1 + penalty)`` of its violation whatever the size of
ψ̂2 (with a fixed penalty the rows grew ~1/ψ̂2² softer as ψ̂2 converged).
"""

from __future__ import annotations

import importlib
import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from exo_hil.control._checks import FloatArray, per_joint
from exo_hil.errors import ControlError

_TINY_ROW = 1e-12
try:  # the clip ufunc itself: np.clip's Python wrapper costs ~3 µs per call
    _clip: Any = importlib.import_module("numpy._core.umath").clip
except (ImportError, AttributeError):  # pragma: no cover - other numpy layouts
    _clip = np.clip  # ||(ψ̂2)_j||² floor for the slack scaling


@dataclass(frozen=True)
class Envelope:
    """Joint-velocity and range-of-motion limits: governor + soft QP rows.

    Parameters
    ----------
    velocity_min, velocity_max : float or sequence of float, rad/s
        Joint-velocity limits; ±inf (the defaults) disables a side.
    position_min, position_max : float or sequence of float, rad
        Range-of-motion limits; ±inf disables a side. Needs ``q`` at every step.
    period_s : float
        Sample period T in s (1 ms in the paper).
    penalty : float
        Weight of the slack relative to the QP's ``E = λ + ||ψ̂2||²``, per row gain
        (the slack of joint j costs ``½ penalty σ_j² / ||(ψ̂2)_j||²``): a violated row
        keeps about ``1/(1 + penalty)`` of its violation.
    position_gain_per_s : float, optional
        α in 1/s of the reference governor: near a range-of-motion limit the
        velocity reference is bounded by ``α (q_max - q)`` and ``α (q_min - q)``.
        Default 2/s; it must stay well below the velocity loop's bandwidth. None
        means α = 1/T (the one-step bound: no braking, not recommended).
    velocity_tolerance_rad_s : float
        Band beyond the velocity limits where the QP rows start to act (>= 0).
    position_tolerance_rad : float
        Band beyond the range-of-motion limits where the QP rows start to act (>= 0).
    reference_governor : bool
        Clip the reference as above (default). False leaves only the QP rows (the
        design before the governor, kept for comparison; it is not stable in closed
        loop, see the module docstring).
    """

    velocity_min: float | tuple[float, ...] = -math.inf
    velocity_max: float | tuple[float, ...] = math.inf
    position_min: float | tuple[float, ...] = -math.inf
    position_max: float | tuple[float, ...] = math.inf
    period_s: float = 0.001
    penalty: float = 1e5
    position_gain_per_s: float | None = 1.0
    velocity_tolerance_rad_s: float = 0.05
    position_tolerance_rad: float = 0.02
    reference_governor: bool = True

    def __post_init__(self) -> None:
        if not (math.isfinite(self.period_s) and self.period_s > 0):
            raise ControlError(f"expected envelope period_s > 0 (s), got {self.period_s!r}")
        g = self.position_gain_per_s
        if g is not None and not (math.isfinite(g) and 0 < g <= 1.0 / self.period_s):
            raise ControlError(
                f"expected envelope position_gain_per_s in (0, 1/period_s], got {g!r}"
            )
        if not (math.isfinite(self.penalty) and self.penalty > 0):
            raise ControlError(f"expected envelope penalty > 0, got {self.penalty!r}")
        for name in ("velocity_tolerance_rad_s", "position_tolerance_rad"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise ControlError(f"expected envelope {name} >= 0, got {v!r}")


class EnvelopeRows:
    """Governor bounds and QP rows of an :class:`Envelope` for n joints (reused buffers).

    Velocity and position limits of joint j act on the same linear form
    ``(ψ̂2 Θ)_j``: the widened position limits become velocity bounds
    ``(q_max + tol_q - q)/T`` and ``(q_min - tol_q - q)/T``, so per joint the
    tighter of the two gives one upper and one lower row (at most 2n rows, each with
    joint j's slack):

        (ψ̂2)_j Θ - σ_j <= min(y_max + tol_v, (q_max + tol_q - q)/T)_j - ŷ0_j
       -(ψ̂2)_j Θ - σ_j <= ŷ0_j - max(y_min - tol_v, (q_min - tol_q - q)/T)_j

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
        inv_t = 1.0 / float(env.period_s)
        gain = env.position_gain_per_s
        self._alpha = inv_t if gain is None else float(gain)
        self._inv_t = inv_t
        self._ymin, self._ymax, self._qmin, self._qmax = ymin, ymax, qmin, qmax
        tv, tq = env.velocity_tolerance_rad_s, env.position_tolerance_rad
        self._rymin, self._rymax = ymin - tv, ymax + tv
        self._rqmin, self._rqmax = qmin - tq, qmax + tq
        self.governed = bool(env.reference_governor)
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
        self.slack_joints = np.array(slack_joints, dtype=np.intp)
        self.n_slack = len(slack_joints)
        col = {j: k for k, j in enumerate(slack_joints)}
        self.slack_cols = np.array([n + col[j] for j in joints.tolist()], dtype=np.intp)
        self._take = np.empty((n, self.m))
        self._ru, self._rl = np.array(self._rymax), np.array(self._rymin)
        self._alpha_q_lim = np.vstack([self._alpha * qmax, self._alpha * qmin])
        self._row_q_lim = np.vstack([self._rqmax * inv_t, self._rqmin * inv_t])
        self._qa, self._qt, self._z2 = np.empty(n), np.empty(n), np.empty((2, n))
        self._gov = np.empty(n)
        self.y0 = np.empty(n)
        self._yhat = np.empty(n)
        self._row_n2 = np.empty(n)

    def govern(self, yd: FloatArray, q: FloatArray | None) -> FloatArray:
        """The reference y_d(s+1) clipped into the admissible band, rad/s (a buffer).

        Returns ``yd`` itself when the governor is off.
        """
        if not self.governed:
            return yd
        out = self._gov
        if self.needs_q:
            assert q is not None
            qa, z = self._qa, self._z2
            np.multiply(q, self._alpha, out=qa)
            np.subtract(self._alpha_q_lim, qa, out=z)  # [α(q_max - q); α(q_min - q)]
            _clip(yd, z[1], z[0], out)
            _clip(out, self._ymin, self._ymax, out)
        else:
            _clip(yd, self._ymin, self._ymax, out)
        return out

    def row_bounds(self, q: FloatArray | None) -> tuple[FloatArray, FloatArray]:
        """Velocity-equivalent bounds (lower, upper) of the rows per joint, rad/s."""
        rl, ru = self._rl, self._ru
        if self.needs_q:
            assert q is not None
            qt, z = self._qt, self._z2
            np.multiply(q, self._inv_t, out=qt)
            np.subtract(self._row_q_lim, qt, out=z)  # widened position limits, / T
            np.minimum(z[0], self._rymax, out=ru)
            np.maximum(z[1], self._rymin, out=rl)
        return rl, ru

    def inactive(
        self,
        theta: FloatArray,
        yd: FloatArray,
        e: FloatArray,
        neg_psi2_t: FloatArray,
        q: FloatArray | None,
    ) -> bool:
        """True if the increment Θ satisfies every row with zero slack.

        Computes the row bounds and ``ŷ0 = y_d(s+1) - e*`` (kept in :attr:`y0` for
        :meth:`fill`), then checks ``rl <= ŷ0 + ψ̂2 Θ <= ru`` per joint (an infinite
        side always holds).
        """
        rl, ru = self.row_bounds(q)
        y0, yhat = self.y0, self._yhat
        np.subtract(yd, e, out=y0)
        theta.dot(neg_psi2_t, yhat)  # -ψ̂2 Θ
        np.subtract(y0, yhat, out=yhat)  # ŷ(s+1) = ŷ0 + ψ̂2 Θ
        yl = yhat.tolist()
        return all(lo <= v <= hi for lo, v, hi in zip(rl.tolist(), yl, ru.tolist(), strict=True))

    def fill(
        self,
        G: FloatArray,
        h: FloatArray,
        neg_psi2_t: FloatArray,
        y0: FloatArray,
        q: FloatArray | None,
        *,
        bounds_ready: bool = False,
    ) -> None:
        """Write the Θ-columns of G (m, nx) and h (m,) for this sample in place.

        ``neg_psi2_t`` is -ψ̂2ᵀ (n, n); ``y0`` is ŷ0 (n,) rad/s; ``q`` (n,) rad. The
        slack columns of G are constant and set once by the caller. ``bounds_ready``:
        :meth:`inactive` has just computed the row bounds for this ``q``.
        """
        n = self.n
        zl, zu = (self._rl, self._ru) if bounds_ready else self.row_bounds(q)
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

    def slack_weights(self, neg_psi2_t: FloatArray, out: FloatArray) -> None:
        """Write ``penalty / ||(ψ̂2)_j||²`` for the slack joints into ``out`` (n_slack,)."""
        n2 = self._row_n2
        np.einsum("ij,ij->j", neg_psi2_t, neg_psi2_t, out=n2)  # column j of -ψ̂2ᵀ = row j
        np.maximum(n2, _TINY_ROW, out=n2)
        np.divide(self.env.penalty, n2[self.slack_joints], out=out)

    def set_slack_columns(self, G: FloatArray) -> None:
        """Write the constant -1 entries of the slack columns of G."""
        G[np.arange(self.m), self.slack_cols] = -1.0
