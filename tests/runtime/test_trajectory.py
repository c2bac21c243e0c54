"""Reference trajectories: the paper's profile, the reciprocating one, the start move."""

from __future__ import annotations

import math

import numpy as np
import pytest

from exo_hil.runtime.trajectory import QuinticMove, ReferenceRows, therapy_trajectory

Q0 = np.array([0.1, -0.2, 0.3])
C = np.array([0.2, 0.3, 0.25])
P = np.array([6.0, 5.0, 4.0])


@pytest.mark.parametrize("kind", ["paper", "reciprocating"])
def test_sampled_reference_equals_pointwise_reference(kind: str) -> None:
    traj = therapy_trajectory(kind, Q0, C, P, 20.0)
    times = np.arange(2001, dtype=np.float64) * 1e-3
    rows = traj.sample(times)
    for k in (0, 1, 999, 2000):
        ref = traj.at(k * 1e-3)
        assert np.array_equal(rows.q_rad[k], ref.q_rad)
        assert np.array_equal(rows.dq_rad_s[k], ref.dq_rad_s)
        assert np.array_equal(rows.ddq_rad_s2[k], ref.ddq_rad_s2)


@pytest.mark.parametrize("kind", ["paper", "reciprocating"])
def test_velocity_is_the_derivative_of_position(kind: str) -> None:
    traj = therapy_trajectory(kind, Q0, C, P, 20.0)
    h = 1e-6
    for t in (0.3, 2.0, 7.7):
        num = (traj.at(t + h).q_rad - traj.at(t - h).q_rad) / (2 * h)
        assert np.allclose(num, traj.at(t).dq_rad_s, atol=1e-7)
        num2 = (traj.at(t + h).dq_rad_s - traj.at(t - h).dq_rad_s) / (2 * h)
        assert np.allclose(num2, traj.at(t).ddq_rad_s2, atol=1e-6)


def test_paper_profile_is_the_spec_formula() -> None:
    traj = therapy_trajectory("paper", Q0, C, P, 20.0)
    t = 1.25
    w = 2 * math.pi / P
    assert np.allclose(traj.at(t).dq_rad_s, C * (1 - np.cos(w * t)))
    assert np.allclose(traj.at(t).q_rad, Q0 + C * t - C / w * np.sin(w * t))


def test_quintic_move_starts_and_ends_at_rest() -> None:
    move = QuinticMove(Q0, Q0 + 1.0, 2.0)
    rows = move.sample(np.array([-1.0, 0.0, 1.0, 2.0, 3.0]))
    assert np.array_equal(rows.q_rad[0], Q0) and np.array_equal(rows.q_rad[1], Q0)
    assert np.allclose(rows.q_rad[2], Q0 + 0.5)
    assert np.allclose(rows.q_rad[3], Q0 + 1.0) and np.allclose(rows.q_rad[4], Q0 + 1.0)
    for k in (0, 1, 3, 4):
        assert np.allclose(rows.dq_rad_s[k], 0.0) and np.allclose(rows.ddq_rad_s2[k], 0.0)
    for t in (0.0, 0.4, 1.3, 2.0):
        assert np.allclose(
            move.sample(np.array([t])).q_rad[0], move.at(t).q_rad, rtol=0, atol=1e-15
        )
    still = QuinticMove(Q0, Q0 + 1.0, 0.0).sample(np.array([0.0, 1.0]))
    assert np.array_equal(still.q_rad, np.vstack([Q0 + 1.0] * 2))


def test_reference_rows_sampled_ahead_in_blocks_equal_the_pointwise_reference() -> None:
    traj = therapy_trajectory("paper", Q0, C, P, 20.0)
    rows = ReferenceRows(traj, 1e-3, 1000, first=100, block=7)
    for k in range(1000):
        ref, dq_next = rows.at(k)
        want = traj.at(k * 1e-3)
        assert np.array_equal(ref.q_rad, want.q_rad), k
        assert np.array_equal(ref.ddq_rad_s2, want.ddq_rad_s2), k
        assert np.array_equal(dq_next, traj.at((k + 1) * 1e-3).dq_rad_s), k
    with pytest.raises(ValueError):
        ref.q_rad[0] = 1.0  # shared with the controller and the log: read-only
