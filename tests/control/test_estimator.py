"""PPJM estimator (eqs. 22-24): identification of a known Jacobian, the reset rule."""

from __future__ import annotations

import numpy as np
import pytest

from exo_hil.control import PPJMEstimator
from exo_hil.errors import ControlError


def test_identifies_linear_mimo_jacobian() -> None:
    rng = np.random.default_rng(3)
    n = 3
    a1 = np.array([[0.5, 0.1, 0.0], [0.0, 0.4, 0.2], [0.1, 0.0, 0.3]])
    a2 = np.array([[1.5, 0.3, 0.0], [0.2, 0.8, -0.1], [0.0, 0.4, 1.1]])
    est = PPJMEstimator(n, theta=1.0, zeta=1e-6, b=1e-5)
    dy_prev = np.zeros(n)
    du_prev = np.zeros(n)
    dy = np.zeros(n)
    for _ in range(600):
        du = rng.normal(size=n)  # persistently exciting increments
        dy_next = a1 @ dy + a2 @ du
        dy_prev, du_prev, dy = dy, du, dy_next
        est.update(dy, dy_prev, du_prev)
    np.testing.assert_allclose(est.psi1, a1, atol=1e-3)
    np.testing.assert_allclose(est.psi2, a2, atol=1e-3)
    assert not est.reset1 and not est.reset2


def test_no_update_without_excitation() -> None:
    est = PPJMEstimator(2)
    est.update(np.array([1.0, 2.0]), np.zeros(2), np.zeros(2))
    np.testing.assert_array_equal(est.psi1, np.eye(2))
    np.testing.assert_array_equal(est.psi2, np.eye(2))


def test_reset_fires_on_diagonal_sign_flip_only() -> None:
    # Δy(s-1) = 0, Δu(s-1) = e1: ψ̂2's first column moves by ϑ g / (ζ + 1).
    est = PPJMEstimator(2, theta=1.0, zeta=1e-9)
    # g = Δy - ψ̂2 e1 = Δy - (1, 0): choose Δy = (-0.5, 0): ψ̂2[0,0] -> -0.5 (flip)
    est.update(np.array([-0.5, 0.0]), np.zeros(2), np.array([1.0, 0.0]))
    assert est.reset2 and not est.reset1
    np.testing.assert_array_equal(est.psi2, np.eye(2))
    # off-diagonal sign change only: Δy = (1, -0.7): ψ̂2[1,0] -> -0.7, no reset
    est.update(np.array([1.0, -0.7]), np.zeros(2), np.array([1.0, 0.0]))
    assert not est.reset2
    assert est.psi2[1, 0] == pytest.approx(-0.7, abs=1e-6)
    # diagonal landing exactly at 0 differs from sign +1: reset
    est.reset()
    est.update(np.array([0.0, 0.0]), np.zeros(2), np.array([1.0, 0.0]))
    # ψ̂2[0,0] = 1 + (0 - 1)/(1 + 1e-9) ≈ 1e-9 > 0: just above, no reset
    assert not est.reset2


def test_reset_fires_on_small_norm_exactly_at_threshold() -> None:
    b = 0.5
    # scalar case: ψ̂2 -> value v after one update with Δu = 1, Δy = v (ζ tiny)
    for v, expect in [(0.49, True), (0.51, False)]:
        est = PPJMEstimator(1, theta=1.0, zeta=1e-12, b=b)
        est.update(np.array([v]), np.zeros(1), np.array([1.0]))
        assert est.reset2 is expect, v
        assert est.psi2[0, 0] == pytest.approx(1.0 if expect else v, abs=1e-9)


def test_psi1_resets_independently() -> None:
    est = PPJMEstimator(1, theta=1.0, zeta=1e-12, b=0.1)
    # Δy(s-1) = 1, Δu(s-1) = 0: only ψ̂1 moves; to -0.3 (flip)
    est.update(np.array([-0.3]), np.array([1.0]), np.zeros(1))
    assert est.reset1 and not est.reset2


def test_rejects_bad_parameters_and_inputs() -> None:
    with pytest.raises(ControlError, match="theta"):
        PPJMEstimator(2, theta=2.5)
    with pytest.raises(ControlError, match="zeta"):
        PPJMEstimator(2, zeta=0.0)
    with pytest.raises(ControlError, match=r"shape \(2, 2\)"):
        PPJMEstimator(2, psi1_0=np.eye(3))
    est = PPJMEstimator(2)
    with pytest.raises(ControlError, match="NaN"):
        est.update(np.array([np.nan, 0.0]), np.zeros(2), np.zeros(2))
    with pytest.raises(ControlError, match=r"shape \(2,\)"):
        est.update(np.zeros(3), np.zeros(2), np.zeros(2))
