"""Rigid-body model: URDF loader, RNEA, regressor (vs Pinocchio), ASMC tracking."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from exo_hil.control import (
    ASMC,
    ActuatorLimits,
    forward_dynamics,
    load_urdf,
    mass_matrix,
    parse_urdf,
    regressor,
    rnea,
)
from exo_hil.control.rigid_body import regressor_reference
from exo_hil.errors import ControlError

URDF = Path(__file__).parent / "data" / "three_link.urdf"
MODEL = load_urdf(URDF)
MODELS = Path(__file__).parents[2] / "firmware_sim" / "models"
MODEL5 = load_urdf(sorted(MODELS.glob("*5*.urdf"))[0])

states = st.lists(st.floats(-3.0, 3.0), min_size=12, max_size=12)


def test_loader_reads_chain() -> None:
    assert MODEL.n == 3
    assert [j.name for j in MODEL.joints] == ["shoulder", "elbow", "wrist"]
    np.testing.assert_allclose(MODEL.joints[2].axis, [0.0, 0.6, 0.8])
    # masses (the fixed massless tool link adds nothing)
    np.testing.assert_allclose(MODEL.params[:, 0], [2.1, 1.3, 0.45])


@settings(max_examples=40, deadline=None)
@given(states)
def test_regressor_equals_own_rnea(vals: list[float]) -> None:
    q, dq, ddq, _ = np.array(vals).reshape(4, 3)
    y = regressor(MODEL, q, dq, dq, ddq)
    assert y.shape == (3, 30)
    np.testing.assert_allclose(y @ MODEL.param_vector, rnea(MODEL, q, dq, ddq), atol=1e-10)


@settings(max_examples=30, deadline=None)
@given(states)
def test_regressor_is_linear_in_parameters_and_separates_terms(vals: list[float]) -> None:
    q, dq, dqr, ddqr = np.array(vals).reshape(4, 3)
    y = regressor(MODEL, q, dq, dqr, ddqr)
    other = MODEL.with_params(MODEL.params * np.array([[1.3], [0.7], [1.1]]))
    np.testing.assert_allclose(
        regressor(other, q, dq, dqr, ddqr) @ other.param_vector,
        y @ other.param_vector,
        atol=1e-12,
    )
    # H q̈r part and G part: dq = dqr = 0 gives H(q) q̈r + G(q)
    y0 = regressor(MODEL, q, np.zeros(3), np.zeros(3), ddqr)
    g = rnea(MODEL, q, np.zeros(3), np.zeros(3))
    np.testing.assert_allclose(
        y0 @ MODEL.param_vector, mass_matrix(MODEL, q) @ ddqr + g, atol=1e-10
    )


def test_regressor_and_rnea_match_pinocchio() -> None:
    pin = pytest.importorskip("pinocchio")
    pm = pin.buildModelFromUrdf(str(URDF))
    data = pm.createData()
    rng = np.random.default_rng(7)
    for _ in range(25):
        q, dq, ddq = rng.uniform(-2.5, 2.5, size=(3, 3))
        ref = pin.rnea(pm, data, q, dq, ddq)
        np.testing.assert_allclose(rnea(MODEL, q, dq, ddq), ref, atol=1e-10)
        y = regressor(MODEL, q, dq, dq, ddq)
        np.testing.assert_allclose(y @ MODEL.param_vector, ref, atol=1e-10)
        np.testing.assert_allclose(mass_matrix(MODEL, q), pin.crba(pm, data, q), atol=1e-10)


def test_forward_dynamics_inverts_rnea() -> None:
    rng = np.random.default_rng(2)
    q, dq, tau = rng.normal(size=(3, 3))
    ddq = forward_dynamics(MODEL, q, dq, tau)
    np.testing.assert_allclose(rnea(MODEL, q, dq, ddq), tau, atol=1e-10)


def test_fixed_joint_inertia_is_merged() -> None:
    text = URDF.read_text().replace(
        '<link name="tool"/>',
        """<link name="tool">
    <inertial><origin xyz="0 0 0"/><mass value="0.2"/>
    <inertia ixx="1e-4" ixy="0" ixz="0" iyy="1e-4" iyz="0" izz="1e-4"/></inertial></link>""",
    )
    m = parse_urdf(text)
    assert m.params[2, 0] == pytest.approx(0.65)
    # the tool's COM is 0.1 m below the hand frame: first moment picks it up
    assert m.params[2, 3] == pytest.approx(0.45 * -0.06 + 0.2 * -0.1)


def test_loader_errors() -> None:
    with pytest.raises(ControlError, match="parse error"):
        parse_urdf("<robot>")
    with pytest.raises(ControlError, match="prismatic"):
        parse_urdf(URDF.read_text().replace('type="revolute"', 'type="prismatic"', 1))
    with pytest.raises(ControlError, match="readable"):
        load_urdf(URDF.parent / "missing.urdf")
    with pytest.raises(ControlError, match="shape"):
        rnea(MODEL, np.zeros(2), np.zeros(3), np.zeros(3))


def _simulate_asmc(seconds: float, nominal_scale: float) -> tuple[np.ndarray, np.ndarray]:
    T = 0.001
    rng = np.random.default_rng(11)
    nominal = MODEL.perturbed(nominal_scale, rng)
    # K_D = 5 (paper) on the light wrist would make K_D T / I > 2 (unstable in
    # discrete time), so the wrist gets a smaller gain.
    ctrl = ASMC(
        nominal,
        lam=2.0,
        k_d=[5.0, 5.0, 0.3],
        gamma_a=20.0,
        period_s=T,
        limits=ActuatorLimits.build(3, du_min=-0.5, du_max=0.5, u_min=-40.0, u_max=40.0),
    )
    steps = int(seconds / T)
    t = np.arange(steps + 1) * T
    c = np.array([np.pi / 24, np.pi / 8, np.pi / 12])
    per = np.array([6.0, 5.0, 4.0])
    w = 2 * np.pi / per
    q0 = np.array([0.1, -0.2, 0.1])
    qd = q0 + c * t[:, None] - c / w * np.sin(w * t[:, None])
    dqd = c * (1 - np.cos(w * t[:, None]))
    ddqd = c * w * np.sin(w * t[:, None])
    # start at rest under gravity compensation of the *true* model
    q = q0.copy()
    dq = np.zeros(3)
    ctrl._u = rnea(MODEL, q, dq, np.zeros(3))
    err = []
    for s in range(steps):
        tau = ctrl.step(q, dq, qd[s], dqd[s], ddqd[s])
        ddq = forward_dynamics(MODEL, q, dq, tau)  # semi-implicit Euler, true model
        dq = dq + T * ddq
        q = q + T * dq
        err.append(np.concatenate([q - qd[s + 1], dq - dqd[s + 1]]))
    return np.array(err), ctrl.a_hat


def test_asmc_tracks_three_link_arm_with_perturbed_model() -> None:
    err, a_hat = _simulate_asmc(2.0, 0.3)
    assert np.isfinite(err).all() and np.isfinite(a_hat).all()
    vel_rms_late = np.sqrt(np.mean(err[1000:, 3:] ** 2, axis=0))
    pos_max_late = np.max(np.abs(err[1000:, :3]), axis=0)
    print("ASMC late velocity RMS", vel_rms_late, "position max", pos_max_late)
    assert (vel_rms_late < 0.05).all(), vel_rms_late
    assert (pos_max_late < 0.03).all(), pos_max_late


@settings(max_examples=60, deadline=None)
@given(st.lists(st.floats(-3.0, 3.0), min_size=20, max_size=20), st.sampled_from(["3", "5"]))
def test_fast_regressor_equals_the_textbook_recursion(vals: list[float], dof: str) -> None:
    model = MODEL if dof == "3" else MODEL5
    n = model.n
    q, dq, dqr, ddqr = (np.array(vals[k * 5 : k * 5 + n]) for k in range(4))
    fast = regressor(model, q, dq, dqr, ddqr)
    ref = regressor_reference(model, q, dq, dqr, ddqr)
    assert fast.shape == ref.shape == (n, 10 * n)
    assert np.allclose(fast, ref, rtol=1e-12, atol=1e-12)


@settings(max_examples=60, deadline=None)
@given(st.lists(st.floats(-3.0, 3.0), min_size=20, max_size=20), st.sampled_from(["3", "5"]))
def test_compiled_regressor_equals_the_textbook_recursion(vals: list[float], dof: str) -> None:
    """ASMC's regressor (numba) against the reference recursion and the numpy one, to
    round-off; its buffer is reused, the entries below the block triangle stay zero."""
    from exo_hil.control.regressor_jit import CompiledRegressor

    model = MODEL if dof == "3" else MODEL5
    n = model.n
    q, dq, dqr, ddqr = (np.array(vals[k * 5 : k * 5 + n]) for k in range(4))
    compiled = CompiledRegressor(model)
    compiled(ddqr, dqr, dq, q)  # another state first: the buffer is overwritten
    got = compiled(q, dq, dqr, ddqr)
    ref = regressor_reference(model, q, dq, dqr, ddqr)
    assert got.shape == ref.shape == (n, 10 * n)
    assert np.allclose(got, ref, rtol=1e-12, atol=1e-12)
    assert np.allclose(got, regressor(model, q, dq, dqr, ddqr), rtol=1e-12, atol=1e-12)


def test_compiled_regressor_refuses_a_bad_state() -> None:
    from exo_hil.control.regressor_jit import CompiledRegressor

    compiled = CompiledRegressor(MODEL)
    ok = np.zeros(MODEL.n)
    with pytest.raises(ControlError, match="finite joint vectors"):
        compiled(np.array([0.0, np.nan, 0.0]), ok, ok, ok)
    with pytest.raises(ControlError, match="shape"):
        compiled(np.zeros(MODEL.n + 1), ok, ok, ok)


def test_the_compiled_regressor_is_compiled_when_built_not_at_its_first_call() -> None:
    """Built before a session enables its drives, it compiles (or loads numba's cache)
    then: a first call that compiles takes 0.5-3 s, and in a realtime session's first
    cycle the drives' 20 ms watchdog trips (it did, once)."""
    from exo_hil.control import regressor_jit

    regressor_jit._KERNEL = None  # as in a fresh process
    compiled = regressor_jit.CompiledRegressor(MODEL)
    assert compiled._kernel.signatures, "not compiled when built"
