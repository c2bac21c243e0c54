"""The hot step (box problem, and envelope) equals the checked step."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from exo_hil.control import Envelope, HildrethSolver, QPStatus
from exo_hil.control.qp import hildreth_box_sweeps
from exo_hil.errors import ControlError

from .helpers import paper_mfacc


def _loop(ctrl_fast: object, ctrl_gen: object, n: int, seed: int, steps: int, atol: float) -> None:
    rng = np.random.default_rng(seed)
    y = np.zeros(n)
    for _ in range(steps):
        yd = rng.normal(scale=0.3, size=n)
        q = rng.uniform(-0.3, 0.3, n)
        # the general path is called directly; u_applied = the fast controller's last
        # command (perturbed, as a drive clamping would, on every other step) keeps
        # both states in step (no accumulation of round-off)
        u_a = ctrl_fast.u_prev  # type: ignore[attr-defined]
        ua = None
        if rng.random() < 0.5:
            ua = u_a = u_a + rng.uniform(-0.01, 0.01, n)
        u_f = ctrl_fast.step(y, yd, q=q, u_applied=ua)  # type: ignore[attr-defined]
        u_g = ctrl_gen._checked_step(y, yd, q, u_a)  # type: ignore[attr-defined]
        np.testing.assert_allclose(u_f, u_g, rtol=0, atol=atol)
        lf, lg = ctrl_fast.last, ctrl_gen.last  # type: ignore[attr-defined]
        assert lf.backend == lg.backend
        assert lf.iterations == lg.iterations and lf.status is lg.status
        np.testing.assert_allclose(lf.psi2, lg.psi2, rtol=0, atol=1e3 * atol)
        y = y + 0.05 * (u_f - y) + rng.normal(scale=0.01, size=n)


@settings(max_examples=25, deadline=None)
@given(st.integers(1, 6), st.integers(0, 2**32 - 1), st.sampled_from(["clip", "hildreth"]))
def test_box_fast_path_matches_general_path(n: int, seed: int, qp: str) -> None:
    kw = {"gamma": np.random.default_rng(seed).uniform(1.0, 255.0, n), "qp": qp}
    # the checked twin always gets u_applied (= the hot twin's u(s-1), perturbed or
    # not), so its Δu(s-1) is rebuilt as (Δu + u_applied) - u(s-1): round-off apart
    # (bit for bit with equal inputs: tests/control/test_delay_fastpath.py)
    _loop(paper_mfacc(n, **kw), paper_mfacc(n, **kw), n, seed, 40, 1e-15 if qp == "clip" else 1e-12)


@settings(max_examples=10, deadline=None)
@given(st.integers(1, 5), st.integers(0, 2**32 - 1), st.sampled_from(["piqp", "hildreth"]))
def test_envelope_fast_path_matches_general_path(n: int, seed: int, qp: str) -> None:
    env = Envelope(velocity_min=-0.2, velocity_max=0.2, position_min=-0.25, position_max=0.25)
    kw = {"qp": qp, "envelope": env, "du_min": -0.5, "du_max": 0.5, "on_qp_failure": "clip"}
    fast, gen = paper_mfacc(n, **kw), paper_mfacc(n, **kw)
    rng = np.random.default_rng(seed)
    y = np.zeros(n)
    for _ in range(30):
        yd = rng.normal(scale=0.5, size=n)
        q = rng.uniform(-0.4, 0.4, n)
        u_a = fast.u_prev
        u_f = fast.step(y, yd, q=q)
        status_f = fast.info()["qp_status"]
        u_g = gen._checked_step(y, yd, q, u_a)
        status_g = gen.info()["qp_status"]
        assert status_f == status_g
        # the same problem up to round-off (Hildreth's 20 sweeps amplify it a little);
        # a PIQP solve that ran out of iterations (seed 162, n = 2: both paths at 100)
        # hands both the last interior iterate, where round-off has had 100 iterations
        # to grow: they agree to the solver's progress, not to round-off
        unconverged = qp == "piqp" and status_f != "solved"
        np.testing.assert_allclose(u_f, u_g, rtol=0, atol=1e-4 if unconverged else 1e-9)
        y = y + 0.3 * (u_f - y)


@settings(max_examples=100, deadline=None)
@given(
    st.integers(1, 6),
    st.integers(0, 2**32 - 1),
    st.sampled_from([1, 2, 20]),
    st.sampled_from([1e-9, 1e-3, 0.01, 0.5]),
)
def test_hildreth_box_sweeps_is_algorithm_1(n: int, seed: int, iter_max: int, eps0: float) -> None:
    rng = np.random.default_rng(seed)
    x_unc = rng.normal(scale=0.05, size=n) * rng.choice([1e-6, 1e-3, 1.0], n)
    lb = -rng.uniform(0.0, 0.05, n)
    ub = rng.uniform(0.0, 0.05, n)
    x_clip = np.clip(x_unc, lb, ub)
    res = HildrethSolver(iter_max=iter_max, eps0=eps0).solve(
        np.eye(n), -x_unc, np.zeros((0, n)), np.zeros(0), x_lb=lb, x_ub=ub
    )
    np.testing.assert_allclose(res.x, x_clip, rtol=0, atol=1e-15)
    assert hildreth_box_sweeps(x_unc, x_clip, iter_max, eps0) == (res.iterations, res.status)


@pytest.mark.filterwarnings("ignore:overflow:RuntimeWarning")
def test_fast_path_rejects_bad_inputs_without_touching_state() -> None:
    c = paper_mfacc(3, qp="clip")
    ref = paper_mfacc(3, qp="clip")
    cases: tuple[dict[str, Any], ...] = (
        {"y": np.array([0.0, np.nan, 0.0]), "yd": np.zeros(3)},
        {"y": np.zeros(3), "yd": np.array([1e200, 0.0, 0.0]), "match": "1e150"},
        {"y": np.zeros(3), "yd": np.zeros(3), "q": np.array([0.0, np.inf, 0.0])},
        {"y": np.zeros(3), "yd": np.zeros(3), "q": np.zeros(2)},
    )
    for bad in cases:
        with pytest.raises(ControlError, match=bad.pop("match", None)):
            c.step(bad["y"], bad["yd"], q=bad.get("q"))
    np.testing.assert_array_equal(c.step(np.ones(3), np.ones(3)), ref.step(np.ones(3), np.ones(3)))
    assert c.last.status is QPStatus.SOLVED
