"""Patient-safety envelope in closed loop: inertia + gravity + damping plants, 20 s.

The paper's gains, limits (|u| <= 10 N·m, |Δu| <= 0.02 N·m/sample) and velocity
references (spec §6); velocity limits at 80 % of each reference peak and a range of
motion the reference leaves at 40 % of the run. Tolerances asserted here are the
ones documented in exo_hil/control/envelope.py (measured, with margin).
"""

from __future__ import annotations

import numpy as np
import pytest

from exo_hil.control import Envelope

from .helpers import paper_mfacc

T = 0.001
C = np.array([np.pi / 24, np.pi / 8, np.pi / 12, np.pi / 12, np.pi / 4])
PER = np.array([6.0, 5.0, 4.0, 3.0, 2.0])
VEL_TOL = 0.02  # rad/s above the limit, from t = 0 (measured <= 0.014)
POS_TOL = 0.005  # rad outside the window (measured <= 1e-4)


class GravityPlant:
    """M q̈ = u + d - g sin(q) - D q̇ with a coupled constant M (ψ2 ≈ T M⁻¹ ≈ 0.003-0.017)."""

    def __init__(self, n: int) -> None:
        m = np.diag([0.3, 0.2, 0.1, 0.06, 0.06][:n]) + 0.01 * (np.ones((n, n)) - np.eye(n))
        self.m_inv = np.linalg.inv(m)
        self.g = np.array([1.5, 1.0, 0.5, 0.2, 0.1][:n])
        self.q = np.zeros(n)
        self.v = np.zeros(n)

    def step(self, u: np.ndarray, d: np.ndarray | None = None) -> None:
        tau = u - self.g * np.sin(self.q) - 0.05 * self.v
        if d is not None:
            tau = tau + d
        self.v = self.v + T * (self.m_inv @ tau)
        self.q = self.q + T * self.v


def reference(n: int, seconds: float) -> tuple[np.ndarray, np.ndarray]:
    t = np.arange(int(seconds / T) + 1)[:, None] * T
    c, p = C[:n], PER[:n]
    return c * (1 - np.cos(2 * np.pi * t / p)), c * t - c * p / (2 * np.pi) * np.sin(
        2 * np.pi * t / p
    )


def limits(n: int) -> tuple[np.ndarray, np.ndarray]:
    _, qd = reference(n, 20.0)
    return 0.8 * 2 * C[:n], qd[8000]  # velocity limit, upper end of the window


def run(
    n: int,
    env: Envelope | None,
    seconds: float,
    *,
    push: np.ndarray | None = None,
    stop_above: float = np.inf,
    **kw: object,
) -> dict[str, np.ndarray]:
    yd, _ = reference(n, seconds)
    ctrl = paper_mfacc(n, envelope=env, **kw)
    plant = GravityPlant(n)
    steps = int(seconds / T)
    v, q, u_all = np.empty((steps, n)), np.empty((steps, n)), np.empty((steps, n))
    u_prev = np.zeros(n)
    for s in range(steps):
        u = ctrl.step(plant.v, yd[s + 1], q=plant.q)
        du = u - u_prev
        assert (np.abs(du) <= 0.02 + 1e-12).all() and (np.abs(u) <= 10 + 1e-12).all()
        u_prev = u
        d = push if push is not None and 10000 <= s < 10500 else None
        plant.step(u, d)
        v[s], q[s], u_all[s] = plant.v, plant.q, u
        if not np.abs(plant.v).max() < stop_above:
            return {"v": v[: s + 1], "q": q[: s + 1], "u": u_all[: s + 1]}
    return {"v": v, "q": q, "u": u_all}


def envelope(n: int, **kw: object) -> Envelope:
    vmax, qmax = limits(n)
    return Envelope(
        velocity_min=tuple(-vmax),
        velocity_max=tuple(vmax),
        position_min=-0.2,
        position_max=tuple(qmax),
        period_s=T,
        penalty=1e4,
        **kw,  # type: ignore[arg-type]
    )


@pytest.mark.parametrize("n", [3, 5])
def test_governed_envelope_holds_for_20_s(n: int) -> None:
    vmax, qmax = limits(n)
    r = run(n, envelope(n), 20.0, qp="piqp")
    v, q = r["v"], r["q"]
    assert len(v) == 20000 and np.isfinite(v).all()
    over_v = np.max(np.abs(v) - vmax)
    over_q = max(float(np.max(q - qmax)), float(np.max(-0.2 - q)))
    assert over_v <= VEL_TOL, over_v
    assert over_q <= POS_TOL, over_q
    # the window is reached and held: every joint ends within 5 mrad of q_max
    assert np.all(q[-1] > qmax - 0.005), qmax - q[-1]


def test_rows_only_envelope_goes_unstable() -> None:
    # The previous design (one-step rows, no governor, no band): the deadbeat gain
    # 1/ψ̂2 grows as ψ̂2 converges and the loop blows up within the 20 s run.
    n = 5
    env = envelope(
        n, reference_governor=False, velocity_tolerance_rad_s=0.0, position_tolerance_rad=0.0
    )
    r = run(n, env, 20.0, qp="piqp", on_qp_failure="clip", stop_above=20.0)
    vmax, _ = limits(n)
    assert np.max(np.abs(r["v"]) - vmax) > 1.0


def test_envelope_far_away_is_the_no_envelope_controller() -> None:
    n = 5
    far = Envelope(velocity_min=-50.0, velocity_max=50.0, position_min=-100.0, position_max=100.0)
    free = run(n, None, 3.0, qp="auto")
    for coupled in ("piqp", "hildreth"):
        held = run(n, far, 3.0, qp="auto", coupled_qp=coupled)
        np.testing.assert_allclose(held["u"], free["u"], rtol=0, atol=1e-9)


def test_push_at_the_range_limit_stays_inside_the_band() -> None:
    # 0.5 s of external torque pushing every joint beyond q_max while it is held there
    n = 5
    _, qmax = limits(n)
    push = np.array([1.0, 0.6, 0.3, 0.15, 0.15])
    r = run(n, envelope(n), 12.0, qp="piqp", push=push)
    assert np.isfinite(r["v"]).all()
    assert float(np.max(r["q"] - qmax)) <= 0.02  # the rows' band (measured 0.005)
