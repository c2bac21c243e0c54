"""The Slotine-Li regressor of :func:`~exo_hil.control.rigid_body.regressor`, compiled.

ASMC's step is the regressor and little else: at 5 joints numpy's block algorithm
takes ≈ 145-190 µs a call (some sixty products of 3×3 to 6×10 matrices, each ≈ 1-3
µs of numpy's dispatch), this one ≈ 9 µs (``tools/bench_control.py``). It is the same
algorithm written as loops over the same blocks, compiled by numba (an LLVM JIT that
installs from a wheel; nothing is compiled at install time). The first call in a
process compiles it (≈ 3 s), or loads numba's on-disk cache of an earlier compilation
(≈ 0.5 s): :class:`CompiledRegressor` does it when it is built, before a session
enables its drives. numba is imported only then, so a session without ASMC never pays
for it.

:func:`~exo_hil.control.rigid_body.regressor_reference` (the textbook recursion)
stays the reference: ``tests/control/test_rigid_body.py`` holds both fast
regressors to it, to round-off (the products' summation order differs from BLAS's).
"""

from __future__ import annotations

import math
from typing import Any, cast

import numpy as np

from exo_hil.control._checks import FloatArray
from exo_hil.control.rigid_body import (
    _L_ENTRIES,
    _X_ENTRIES,
    N_PARAMS,
    RobotModel,
    _check_state,
    _kinematics,
)

__all__ = ["CompiledRegressor"]

_KERNEL: Any = None


def _kernel() -> Any:
    """The compiled kernel (compiled or loaded from numba's cache on first use)."""
    global _KERNEL
    if _KERNEL is None:
        import numba

        try:
            _KERNEL = numba.njit(cache=True, nogil=True)(_regressor_loops)
        except RuntimeError:  # no writable place for numba's cache: compile every time
            _KERNEL = numba.njit(cache=False, nogil=True)(_regressor_loops)
    return _KERNEL


def _regressor_loops(
    state: FloatArray,
    consts: FloatArray,
    gravity: FloatArray,
    lmap: FloatArray,
    xmap: FloatArray,
    y: FloatArray,
) -> bool:
    """:func:`~exo_hil.control.rigid_body.regressor`'s passes as loops, into ``y``;
    False (``y`` untouched) if some entry of ``state`` is not finite.

    ``state`` rows: q, q̇, q̇_r, q̈_r. ``consts`` row i: joint i's A0, A1, A2 (rot(q) =
    A0 + sin q A1 + (1 − cos q) A2), skew(origin), the axis and skew(axis), 48 floats.
    Forward: per joint the link transform X_i (E = rot(q_i)ᵀ, and -E skew(p_i) below
    it) and the columns (v, v_r, a_r) of the link as one 6×3 matrix, X_i times the
    parent's plus S_i (q̇_i, q̇_r,i, q̈_r,i), with a_r += v × S_i q̇_r,i. Backward: the
    per-link 6×10 block L(a_r) + v ×* L(v_r), projected on the joint axis into row i,
    and every block still to be projected carried to the parent's frame by X_iᵀ.
    ``lmap``/``xmap``: the (row, column, component, sign) entries of L(·) and v ×*.
    ``y`` is written in its upper block triangle only (the rest stays zero).
    """
    n = state.shape[1]
    for r in range(4):
        for i in range(n):
            if not math.isfinite(state[r, i]):
                return False
    q, dq, dqr, ddqr = state[0], state[1], state[2], state[3]
    m = N_PARAMS * n
    xs = np.zeros((n, 6, 6))
    cols = np.zeros((n, 6, 3))
    for i in range(n):
        k0 = consts[i]
        s = math.sin(q[i])
        c = 1.0 - math.cos(q[i])
        x = xs[i]
        for r in range(3):
            for t in range(3):
                e = k0[3 * t + r] + s * k0[9 + 3 * t + r] + c * k0[18 + 3 * t + r]
                x[r, t] = e
                x[3 + r, 3 + t] = e
        for r in range(3):
            for t in range(3):
                acc = 0.0
                for k in range(3):
                    acc += x[r, k] * k0[27 + 3 * k + t]
                x[3 + r, t] = -acc
        new = cols[i]
        for r in range(6):
            for t in range(3):
                acc = 0.0
                if i == 0:  # the base: at rest, gravity as a fictitious acceleration
                    if t == 2:
                        for k in range(3):
                            acc -= x[r, 3 + k] * gravity[k]
                else:
                    for k in range(6):
                        acc += x[r, k] * cols[i - 1, k, t]
                new[r, t] = acc
        for r in range(3):
            new[r, 0] += k0[36 + r] * dq[i]
            new[r, 1] += k0[36 + r] * dqr[i]
            new[r, 2] += k0[36 + r] * ddqr[i]
        for r in range(3):
            aw = 0.0
            al = 0.0
            for k in range(3):
                aw += k0[39 + 3 * r + k] * new[k, 0]
                al += k0[39 + 3 * r + k] * new[3 + k, 0]
            new[r, 2] -= aw * dqr[i]
            new[3 + r, 2] -= al * dqr[i]
    work = np.zeros((6, m))  # the blocks still to be projected, link i's at 10 i
    lar = np.zeros((6, N_PARAMS))
    lvr = np.zeros((6, N_PARAMS))
    crf = np.zeros((6, 6))
    tmp = np.zeros(6)
    for i in range(n - 1, -1, -1):
        for e in range(lmap.shape[0]):
            r = int(lmap[e, 0])
            cc = int(lmap[e, 1])
            k = int(lmap[e, 2])
            lar[r, cc] = lmap[e, 3] * cols[i, k, 2]
            lvr[r, cc] = lmap[e, 3] * cols[i, k, 1]
        for e in range(xmap.shape[0]):
            crf[int(xmap[e, 0]), int(xmap[e, 1])] = xmap[e, 3] * cols[i, int(xmap[e, 2]), 0]
        off = N_PARAMS * i
        for r in range(6):
            for cc in range(N_PARAMS):
                acc = 0.0
                for k in range(6):
                    acc += crf[r, k] * lvr[k, cc]
                work[r, off + cc] = lar[r, cc] + acc
        axis = consts[i, 36:39]
        for cc in range(off, m):
            acc = 0.0
            for k in range(3):
                acc += axis[k] * work[k, cc]
            y[i, cc] = acc
        x = xs[i]
        for cc in range(off, m):
            for r in range(6):
                acc = 0.0
                for k in range(6):
                    acc += x[k, r] * work[k, cc]
                tmp[r] = acc
            for r in range(6):
                work[r, cc] = tmp[r]
    return True


def _entries(rows: list[tuple[int, int, int, float]]) -> FloatArray:
    return np.array(rows, dtype=np.float64)


class CompiledRegressor:
    """``CompiledRegressor(model)(q, dq, dqr, ddqr)``: Y(q, q̇, q̇_r, q̈_r), shape
    (n, 10 n), as :func:`~exo_hil.control.rigid_body.regressor` (to round-off).

    The returned array is this object's buffer, overwritten by the next call.
    """

    def __init__(self, model: RobotModel) -> None:
        kin = _kinematics(model)
        self.model = model
        n = self.n = model.n
        self._consts = np.ascontiguousarray(
            [np.concatenate([np.ravel(part) for part in joint]) for joint in kin.joints],
            dtype=np.float64,
        )
        assert self._consts.shape == (n, 48)
        self._gravity = np.asarray(model.gravity, dtype=np.float64).copy()
        self._lmap = _entries(_L_ENTRIES)
        self._xmap = _entries(_X_ENTRIES)
        self._state = np.zeros((4, n))
        self._y = np.zeros((n, N_PARAMS * n))
        self._kernel = _kernel()
        # compile (or load numba's cache) now, while no drive is enabled: the first
        # call otherwise takes 0.5-3 s, inside a realtime session's first cycle
        self._kernel(self._state, self._consts, self._gravity, self._lmap, self._xmap, self._y)

    def __call__(
        self, q: FloatArray, dq: FloatArray, dqr: FloatArray, ddqr: FloatArray
    ) -> FloatArray:
        """Y for this state (finite joint vectors of shape (n,): else ControlError)."""
        st = self._state
        try:
            st[0], st[1], st[2], st[3] = q, dq, dqr, ddqr
        except (ValueError, TypeError):
            _check_state(self.model, q, dq, dqr, ddqr)  # raises, naming the state
            raise
        if not self._kernel(st, self._consts, self._gravity, self._lmap, self._xmap, self._y):
            _check_state(self.model, q, dq, dqr, ddqr)  # raises, naming the state
        return cast(FloatArray, self._y)
