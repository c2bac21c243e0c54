"""QP backends: reference solutions, agreement on the paper's box problem, statuses."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st

from exo_hil.control import ClipSolver, HildrethSolver, PiqpSolver, QPStatus, make_qp_solver
from exo_hil.errors import ControlError, SolverError

# MATLAB quadprog documentation example (spec §5).
QP_H = np.array([[1.0, -1.0], [-1.0, 2.0]])
QP_F = np.array([-2.0, -6.0])
QP_A = np.array([[1.0, 1.0], [-1.0, 2.0], [2.0, 1.0]])
QP_B = np.array([2.0, 2.0, 3.0])
X_REF = np.array([2.0 / 3.0, 4.0 / 3.0])


def objective(P: np.ndarray, q: np.ndarray, x: np.ndarray) -> float:
    return float(0.5 * x @ P @ x + q @ x)


def kkt_brute_force(P: np.ndarray, q: np.ndarray, G: np.ndarray, h: np.ndarray) -> np.ndarray:
    """Exact minimiser by enumerating active sets (small m only)."""
    nx = q.shape[0]
    m = G.shape[0]
    best = None
    best_f = np.inf
    for k in range(0, min(m, nx) + 1):
        for act in itertools.combinations(range(m), k):
            ga = G[list(act)]
            kkt = np.block([[P, ga.T], [ga, np.zeros((k, k))]])
            rhs = np.concatenate([-q, h[list(act)]])
            try:
                sol = np.linalg.solve(kkt, rhs)
            except np.linalg.LinAlgError:
                continue
            x, lam = sol[:nx], sol[nx:]
            if (lam >= -1e-10).all() and (G @ x <= h + 1e-10).all():
                f = objective(P, q, x)
                if f < best_f:
                    best, best_f = x, f
    assert best is not None
    return best


@pytest.mark.parametrize("solver", [HildrethSolver(iter_max=2000, eps0=1e-12), PiqpSolver()])
def test_quadprog_reference_case(solver: HildrethSolver | PiqpSolver) -> None:
    res = solver.solve(QP_H, QP_F, QP_A, QP_B)
    assert res.status is QPStatus.SOLVED
    np.testing.assert_allclose(res.x, X_REF, atol=1e-7)
    assert objective(QP_H, QP_F, res.x) == pytest.approx(-8.2222, abs=1e-4)


def test_quadprog_reference_with_paper_settings_is_close_and_reported() -> None:
    res = HildrethSolver().solve(QP_H, QP_F, QP_A, QP_B)  # iter_max = 20, eps0 = 0.01
    assert res.status in (QPStatus.SOLVED, QPStatus.MAX_ITER)
    assert 1 <= res.iterations <= 20
    assert np.max(np.abs(res.x - X_REF)) < 0.05


def test_hildreth_returns_unconstrained_optimum_without_iterating() -> None:
    P = np.diag([2.0, 3.0])
    q = np.array([-1.0, 1.0])
    res = HildrethSolver().solve(P, q, np.eye(2), np.array([10.0, 10.0]))
    assert res.iterations == 0
    np.testing.assert_allclose(res.x, [0.5, -1.0 / 3.0], rtol=0, atol=1e-15)


box_case = st.tuples(
    st.integers(1, 6),
    st.floats(0.1, 50.0),
    st.integers(0, 2**32 - 1),
)


@settings(max_examples=60, deadline=None)
@given(box_case)
@example((4, 0.25, 4_290_292_575))  # PIQP 1.1e-5 off an almost inactive bound
def test_backends_agree_on_paper_box_problem(case: tuple[int, float, int]) -> None:
    n, c, seed = case
    rng = np.random.default_rng(seed)
    theta_unc = rng.normal(scale=0.1, size=n)
    lb = -rng.uniform(0.0, 0.05, n)
    ub = rng.uniform(0.0, 0.05, n)
    P = c * np.eye(n)
    q = -c * theta_unc
    G = np.vstack([np.eye(n), -np.eye(n)])
    h = np.concatenate([ub, -lb])
    expected = np.clip(theta_unc, lb, ub)
    x_h = HildrethSolver().solve(P, q, G, h)
    x_p = PiqpSolver().solve(P, q, G, h)
    x_c = ClipSolver().solve(P, q, G, h)
    x_pb = PiqpSolver().solve(P, q, np.zeros((0, n)), np.zeros(0), x_lb=lb, x_ub=ub)
    for res in (x_h, x_c):
        assert res.status is QPStatus.SOLVED
        np.testing.assert_allclose(res.x, expected, rtol=0, atol=1e-9)

    def cost(x: np.ndarray) -> float:
        return float(0.5 * x @ P @ x + q @ x)

    # an interior point is exact in the cost, not always in x: where a bound is active
    # with a tiny multiplier z, complementarity s·z <= eps leaves a slack s = eps / z
    # (seen: 1.1e-5 N·m off a bound whose multiplier was 5e-6, cost 1.4e-11 above)
    for res in (x_p, x_pb):
        assert res.status is QPStatus.SOLVED
        assert np.all(G @ res.x <= h + 1e-12)
        assert cost(res.x) - cost(expected) <= 1e-9 * max(1.0, abs(cost(expected)))
        np.testing.assert_allclose(res.x, expected, rtol=0, atol=1e-4)
    assert x_h.iterations <= 2  # one sweep reaches it, the second confirms


def random_coupled(seed: int, nx: int, m: int) -> tuple[np.ndarray, ...]:
    rng = np.random.default_rng(seed)
    a = rng.normal(size=(nx, nx))
    P = a @ a.T + 0.5 * np.eye(nx)
    q = rng.normal(size=nx) * 3
    G = rng.normal(size=(m, nx))
    h = rng.uniform(0.1, 1.0, m)  # x = 0 strictly feasible
    return P, q, G, h


@settings(max_examples=30, deadline=None)
@given(st.integers(0, 2**32 - 1), st.integers(2, 4), st.integers(1, 6))
def test_piqp_matches_kkt_reference_on_coupled_problems(seed: int, nx: int, m: int) -> None:
    P, q, G, h = random_coupled(seed, nx, m)
    ref = kkt_brute_force(P, q, G, h)
    res = PiqpSolver().solve(P, q, G, h)
    assert res.status is QPStatus.SOLVED
    np.testing.assert_allclose(res.x, ref, atol=1e-7)


def test_hildreth_gap_on_coupled_problems_is_bounded_and_reported() -> None:
    gaps = []
    viols = []
    for seed in range(40):
        P, q, G, h = random_coupled(seed, 3, 5)
        ref = kkt_brute_force(P, q, G, h)
        paper = HildrethSolver().solve(P, q, G, h)
        tight = HildrethSolver(iter_max=5000, eps0=1e-13).solve(P, q, G, h)
        assert paper.status in (QPStatus.SOLVED, QPStatus.MAX_ITER)
        np.testing.assert_allclose(tight.x, ref, atol=1e-6)
        gaps.append(float(np.max(np.abs(paper.x - ref))))
        viols.append(float(max(0.0, np.max(G @ paper.x - h))))
    print(
        f"Hildreth (20 sweeps, eps0 0.01): median gap {np.median(gaps):.2e}, "
        f"max gap {max(gaps):.2e}, max violation {max(viols):.2e}"
    )
    assert np.median(gaps) < 0.05
    assert max(viols) < 0.5


def test_piqp_reports_infeasible_without_raising() -> None:
    G = np.array([[1.0, 0.0], [-1.0, 0.0]])
    h = np.array([-1.0, -1.0])  # x0 <= -1 and x0 >= 1
    res = PiqpSolver().solve(np.eye(2), np.zeros(2), G, h)
    assert res.status is QPStatus.INFEASIBLE
    assert not res.status.usable


def test_piqp_resets_up_when_dimensions_change() -> None:
    s = PiqpSolver()
    r1 = s.solve(QP_H, QP_F, QP_A, QP_B)
    r2 = s.solve(np.eye(3), -np.ones(3), np.eye(3), 0.5 * np.ones(3))
    r3 = s.solve(QP_H, QP_F, QP_A, QP_B)
    np.testing.assert_allclose(r1.x, X_REF, atol=1e-7)
    np.testing.assert_allclose(r2.x, 0.5 * np.ones(3), atol=1e-7)
    np.testing.assert_allclose(r3.x, X_REF, atol=1e-7)


def test_clip_refuses_coupled_problems() -> None:
    with pytest.raises(SolverError, match="P = c·I"):
        ClipSolver().solve(QP_H, QP_F, QP_A, QP_B)
    with pytest.raises(SolverError, match="one nonzero"):
        ClipSolver().solve(np.eye(2), QP_F, QP_A, QP_B)


def test_clip_reports_empty_box() -> None:
    res = ClipSolver().solve(
        np.eye(1),
        np.zeros(1),
        np.zeros((0, 1)),
        np.zeros(0),
        x_lb=np.array([1.0]),
        x_ub=np.array([0.0]),
    )
    assert res.status is QPStatus.INFEASIBLE


def test_make_qp_solver_names() -> None:
    assert make_qp_solver("hildreth").name == "hildreth"
    assert make_qp_solver("piqp").name == "piqp"
    assert make_qp_solver("clip").name == "clip"
    with pytest.raises(ControlError, match="hildreth"):
        make_qp_solver("osqp")
    with pytest.raises(ControlError):
        HildrethSolver(iter_max=0)
