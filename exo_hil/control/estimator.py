"""PPJM estimator of the FFDL data model, eqs. (22)-(24), spec §2.

The data model (Ly = Lu = 1) is ``Δy(s+1) = ψ1 Δy(s) + ψ2 Δu(s)`` with
ψ1, ψ2 in R^{n×n}. The estimator is a projection update (eq. 23) with a reset
(eq. 24): ψ̂k := ψ̂k(1) when ``||ψ̂k||_F < b`` or when a *diagonal* entry's sign
differs from its sign in ψ̂k(1) (Decision of spec §2; off-diagonals start at 0).
"""

from __future__ import annotations

import operator
from collections.abc import Callable

import numpy as np
from numpy.typing import ArrayLike

from exo_hil.control._checks import FloatArray, check_n, per_joint, positive, square, vector
from exo_hil.errors import ControlError


class PPJMEstimator:
    """Estimate ψ̂1(s), ψ̂2(s) from velocity and applied-torque increments.

    Parameters
    ----------
    n : int
        Number of joints (outputs = inputs = n).
    theta : float
        Step size ϑ in (0, 2].
    zeta : float
        Regularisation ζ > 0 of the denominator.
    b : float
        Reset threshold on the Frobenius norm (b >= 0).
    psi1_0, psi2_0 : array_like, shape (n, n), optional
        Initial (and reset) values ψ̂1(1), ψ̂2(1); identity by default (spec §6).
    dead_zone : float or array_like, shape (n,)
        Per-output dead zone δ_i >= 0 on the prediction error, rad/s (not in the
        paper; 0, the default, is the paper's eq. 23). Eq. (23) is then driven by
        ``g̃_i = sign(g_i) max(|g_i| - δ_i, 0)`` instead of ``g_i``: the standard
        dead-zone modification of robust adaptive control (Ioannou & Sun, *Robust
        Adaptive Control*, §8.5.4; Hou & Jin's MFAC with bounded noise). With δ above
        the noise floor of the one-step prediction error (velocity quantization,
        differenced twice), noise alone can no longer drag ψ̂ away; real model errors
        larger than δ still adapt.

    Notes
    -----
    Internally the negated transposes are stacked, ``-Ψᵀ = [-ψ̂1ᵀ; -ψ̂2ᵀ]`` of shape
    (2n, n), on top of an identity block, so that g(s) and e*(s) are each one
    vector-matrix product, eq. (23) is one rank-one update ``-Ψᵀ -= ϑ/D · ΔH gᵀ``
    with ``ΔH = [Δy(s-1); Δu(s-1)]``, and both blocks are contiguous for the norms.
    """

    def __init__(
        self,
        n: int,
        *,
        theta: float = 1.0,
        zeta: float = 0.1,
        b: float = 1e-5,
        psi1_0: ArrayLike | None = None,
        psi2_0: ArrayLike | None = None,
        dead_zone: ArrayLike = 0.0,
    ) -> None:
        self.n = n = check_n(n)
        self.theta = positive(theta, "theta (ϑ)", upper=2.0, closed=True)
        dz = per_joint(dead_zone, n, "dead_zone (rad/s)")
        if not (np.isfinite(dz).all() and (dz >= 0).all()):
            raise ControlError(f"expected dead_zone >= 0 (rad/s) per output, got {dz}")
        self.dead_zone = dz
        self._dz_on = bool((dz > 0).any())
        self._g_abs = np.empty(n)
        self.zeta = positive(zeta, "zeta (ζ)")
        if not (np.isfinite(b) and b >= 0):
            raise ControlError(f"expected reset threshold b >= 0, got {b!r}")
        self.b = float(b)
        eye = np.eye(n)
        p1 = square(psi1_0, n, "psi1_0", eye)
        p2 = square(psi2_0, n, "psi2_0", eye)
        self._init_t = np.vstack([p1.T, p2.T])  # (2n, n)
        self._init_t.setflags(write=False)
        self._b2 = self.b * self.b
        self._init_n1 = float(np.sum(p1 * p1))
        self._init_n2 = float(np.sum(p2 * p2))
        if self._init_n1 < self._b2 or self._init_n2 < self._b2:
            raise ControlError(
                f"expected ||psi1_0||_F and ||psi2_0||_F >= b = {self.b}, got "
                f"{np.sqrt(self._init_n1):.3g} and {np.sqrt(self._init_n2):.3g}"
            )
        # A = [-ψ̂1ᵀ; -ψ̂2ᵀ; I] (3n, n) and w = [Δy(s-1); Δu(s-1); Δy(s); 0; r] (5n,):
        # v = w[:3n] gives v·A = Δy(s) - ψ̂1 Δy(s-1) - ψ̂2 Δu(s-1) = g(s) (eq. 23) in
        # one product, and z = w[2n:] = [Δy(s); 0; r] gives z·A = r - ψ̂1 Δy(s), i.e.
        # e*(s) of eq. (25) with r = y_d(s+1) - y(s), again in one product.
        self._init_neg = -self._init_t
        self._init_neg.setflags(write=False)
        self._a = np.vstack([self._init_neg, eye])
        self.a = self._a
        self._neg_t = self._a[: 2 * n]  # -Ψᵀ view, C-contiguous
        flat = self._neg_t.reshape(-1)
        self._flat1 = flat[: n * n]
        self._flat2 = flat[n * n :]
        self._diag1 = flat[0 : n * n : n + 1]  # diagonal of -ψ̂1 (strided view)
        self._diag2 = flat[n * n :: n + 1]
        self.neg_psi1_t = self._neg_t[:n]  # -ψ̂1ᵀ view
        self.neg_psi2_t = self._neg_t[n:]  # -ψ̂2ᵀ view
        self._sign1 = (-np.sign(np.diagonal(p1))).tolist()
        self._sign2 = (-np.sign(np.diagonal(p2))).tolist()
        # w has one spare block after r: the controller copies q there so that one
        # dot product over w[2n:] checks Δy(s), r and q for NaN/inf together
        self.w = np.zeros(6 * n)
        self.v = self.w[: 3 * n]
        self.z = self.w[2 * n : 5 * n]
        self.check = self.w[2 * n :]
        self.spare = self.w[5 * n :]
        self.h = self.w[: 2 * n]
        self.dy_prev = self.w[:n]
        self.du_prev = self.w[n : 2 * n]
        self.dy = self.w[2 * n : 3 * n]
        self.r = self.w[4 * n : 5 * n]
        self._g = np.empty(n)
        self._g_row = self._g.reshape(1, n)
        self._h_col = self.h.reshape(-1, 1)
        self._outer = np.empty((2 * n, n))
        self._k = np.zeros(())
        self.norm2_sq = self._init_n2
        self.reset1 = False
        self.reset2 = False
        self.version = 0  # incremented whenever ψ̂ may have changed (update, reset)
        self._update = self.kernel()

    def reset(self) -> None:
        """Return to ψ̂k(1)."""
        np.copyto(self._neg_t, self._init_neg)
        self.version += 1
        self.w[:] = 0.0
        self.norm2_sq = self._init_n2
        self.reset1 = self.reset2 = False

    @property
    def psi1(self) -> FloatArray:
        """ψ̂1(s), shape (n, n) (a copy)."""
        return -self.neg_psi1_t.T

    @property
    def psi2(self) -> FloatArray:
        """ψ̂2(s), shape (n, n) (a copy)."""
        return -self.neg_psi2_t.T

    def update(self, dy: ArrayLike, dy_prev: ArrayLike, du_prev: ArrayLike) -> None:
        """One step of eqs. (22)-(24).

        Parameters
        ----------
        dy : array_like, shape (n,), rad/s
            Δy(s) = y(s) - y(s-1).
        dy_prev : array_like, shape (n,), rad/s
            Δy(s-1).
        du_prev : array_like, shape (n,), N·m
            Δu(s-1), the increment the drives report as *applied* (spec §2).
        """
        n = self.n
        self.dy[:] = vector(dy, n, "dy (rad/s)")
        self.dy_prev[:] = vector(dy_prev, n, "dy_prev (rad/s)")
        self.du_prev[:] = vector(du_prev, n, "du_prev (N·m)")
        self.update_in_place()

    @staticmethod
    def _reset_needed(flat: FloatArray, diag: FloatArray, sign0: list[float], b2: float) -> bool:
        """Eq. (24) for one block: ||ψ̂k||_F < b or a diagonal sign differs (spec §2).

        The diagonal bounds the norm from below (||ψ̂||_F² >= max_i ψ̂_ii²), so the
        norm's dot product is needed only when that bound is below b².
        """
        vals: list[float] = diag.tolist()
        if sign0[0] < 0.0 and max(sign0) < 0.0:  # the usual case: ψ̂k(1) = I, stored -I
            if max(vals) >= 0.0:
                return True
            biggest = min(vals)
        elif sign0[0] > 0.0 and min(sign0) > 0.0:
            if min(vals) <= 0.0:
                return True
            biggest = max(vals)
        elif any((v > 0) - (v < 0) != s0 for v, s0 in zip(vals, sign0, strict=True)):
            return True
        else:
            biggest = max(abs(v) for v in vals)
        return biggest * biggest < b2 and float(flat.dot(flat)) < b2

    def update_in_place(self) -> None:
        """Hot-path update from the buffer ``v = [Δy(s-1); Δu(s-1); Δy(s)]``.

        The caller writes the three views ``dy_prev``, ``du_prev`` and ``dy`` (all
        shape (n,), finite) before calling; nothing is checked here. Afterwards
        ``norm2_sq`` holds ||ψ̂2(s)||_F² (ψ̂1's norm: :meth:`psi1_norm_sq`).
        """
        self._update()

    def kernel(self) -> Callable[[], float]:
        """Return :meth:`update_in_place` as a closure that also returns ``norm2_sq``.

        :meth:`update_in_place` runs this closure too. Every buffer is bound as a
        closure variable: attribute look-ups cost about as much as two numpy calls at
        n = 5. Scalar dot products are (1, m)·(m,) products into a 1-element buffer,
        read with ``item()`` (~0.25 µs cheaper than a 1-D dot returning a numpy
        scalar). The closure stays valid across :meth:`reset` (buffers are reused).

        With a dead zone, whether eq. (23) is frozen this sample (every
        ``|g_i| <= δ_i``, the usual case once the loop tracks) is decided first, on
        the list of g; ``||ΔH||²`` and the numpy dead-zone arithmetic run only when
        some output adapts. The decision is exact: ``max(|g_i| - δ_i, 0)`` is nonzero
        iff ``|g_i| > δ_i`` (a float difference is positive iff the minuend is
        larger), and both early exits (frozen, ``ΔH = 0``) leave ψ̂ alone. Every
        change of ψ̂ increments :attr:`version`.
        """
        n = self.n
        h = self.h
        v = self.v
        a = self._a
        g = self._g
        k = self._k
        theta = self.theta
        zeta = self.zeta
        outer = self._outer
        h_col = self._h_col
        g_row = self._g_row
        psi_t = self._neg_t
        top = psi_t[:n]
        bottom = psi_t[n:]
        init_top = self._init_neg[:n]
        init_bottom = self._init_neg[n:]
        f1, f2 = self._flat1, self._flat2
        d1, d2 = self._diag1, self._diag2
        s1, s2 = self._sign1, self._sign2
        b2 = self._b2
        init_n2 = self._init_n2
        needed = self._reset_needed
        add = np.add
        mul = np.multiply
        # the usual ψ̂k(1) (identity): all diagonal signs +1, stored as -1 in -Ψᵀ;
        # then eq. (24) reads "some -ψ̂_ii >= 0, or ||ψ̂k||_F < b" (the diagonal
        # bounds the norm from below, so the dot product is rarely needed)
        plain = max(s1) < 0.0 and max(s2) < 0.0
        h_row = h.reshape(1, -1)
        f2_row = f2.reshape(1, -1)
        one = np.empty(1)
        item = one.item
        dz_on = self._dz_on
        dz = self.dead_zone
        dz_list: list[float] = dz.tolist()
        g_abs = self._g_abs
        g_list = g.tolist
        le = operator.le
        fabs = abs

        def update() -> float:
            if dz_on:  # dead zone: g_i -> sign(g_i) max(|g_i| - δ_i, 0)
                v.dot(a, g)
                if all(map(le, map(fabs, g_list()), dz_list)):
                    self.reset1 = self.reset2 = False  # inside on every output: frozen
                    return self.norm2_sq
                h_row.dot(h, one)
                hh = item()
                if hh == 0.0:
                    self.reset1 = self.reset2 = False
                    return self.norm2_sq
                np.abs(g, g_abs)
                np.subtract(g_abs, dz, g_abs)
                np.maximum(g_abs, 0.0, out=g_abs)
                np.sign(g, g)
                mul(g, g_abs, g)
            else:
                h_row.dot(h, one)
                hh = item()
                if hh == 0.0:
                    self.reset1 = self.reset2 = False
                    return self.norm2_sq
                v.dot(a, g)
            self.version += 1
            k[()] = -theta / (zeta + hh)
            mul(g, k, g)
            h_col.dot(g_row, outer)
            add(psi_t, outer, psi_t)
            v1 = d1.tolist()
            v2 = d2.tolist()
            if plain and max(v1 + v2) < 0.0 and v1[0] * v1[0] >= b2 and v2[0] * v2[0] >= b2:
                r1 = r2 = False  # signs kept and ||ψ̂k||_F >= |ψ̂k[0, 0]| >= b
            else:
                r1 = needed(f1, d1, s1, b2)
                r2 = needed(f2, d2, s2, b2)
            if r1:
                top[...] = init_top
            self.reset1 = r1
            self.reset2 = r2
            if r2:
                bottom[...] = init_bottom
                n2 = init_n2
            else:
                f2_row.dot(f2, one)
                n2 = item()
            self.norm2_sq = n2
            return n2

        return update

    def psi1_norm_sq(self) -> float:
        """||ψ̂1(s)||_F²."""
        return float(self._flat1.dot(self._flat1))
