"""The hot steps are the checked step bit for bit; info() is what `last` says.

Two controllers with the same configuration get the same inputs, one on its hot step
(:func:`exo_hil.control.mfacc_hot.make_delay_step` or ``make_box_step``), the
other forced onto the checked step (``fast_path = False``). Commands, the whole
carried state, ``last`` and ``info()`` (as JSON text, so that even the sign of a zero
counts) must be identical after every step, with a delay and without one (both paths
run the same kernels of :mod:`exo_hil.control.mfacc_kernels`; before they did, the
box step without a delay matched to round-off only).
"""

from __future__ import annotations

import json
import math
from typing import Any

import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st

from exo_hil.config import load_config
from exo_hil.control import FFDLMFACC, Envelope, HildrethSolver
from exo_hil.control.estimator import PPJMEstimator
from exo_hil.control.plants import DelayedDrives
from exo_hil.control.protocol import InfoValue, Observation
from exo_hil.control.qp import QPStatus, hildreth_box_sweeps, hildreth_box_sweeps_list
from exo_hil.errors import ControlError
from exo_hil.runtime.controllers import build_controller

from .helpers import paper_mfacc

T = 0.001


def info_via_last(ctrl: FFDLMFACC) -> dict[str, InfoValue]:
    """``info()`` built from ``last`` (the reference the buffer-reading one must equal)."""
    return ctrl.last.as_info(ctrl.name)


def assert_info_is_last(ctrl: FFDLMFACC) -> None:
    got, ref = ctrl.info(), info_via_last(ctrl)
    assert list(got) == list(ref)
    assert json.dumps(got) == json.dumps(ref)


def carried_state(ctrl: FFDLMFACC) -> bytes:
    """Everything a step carries to the next one, and what `last` reads, as bytes."""
    est = ctrl.estimator
    parts = [
        ctrl.ws.u_prev,
        ctrl.ws.y_prev,
        ctrl.ws.ref_prev,
        ctrl.ws.du_in_flight,
        ctrl.ws.theta_unc,
        # Θ_qp is the reports' scratch on the box problem (`last` reports Θ* then,
        # compared below): the clip backend and the box step without a delay leave it
        ctrl.ws.theta_qp if ctrl.ws.backend_used != "clip" and ctrl.input_delay else np.zeros(0),
        ctrl.ws.e_star,
        est.a,
        est.dy_prev,
        est.du_prev,
        np.array(
            [
                est.norm2_sq,
                est.reset1,
                est.reset2,
                ctrl.ws.steps,
                ctrl.ws.had_empty,
                ctrl.ws.maybe_empty,
            ]
        ),
        ctrl.ws.empty_joints,
    ]
    return b"".join(np.ascontiguousarray(p).tobytes() for p in parts)


def assert_same_step(fast: FFDLMFACC, gen: FFDLMFACC, u_f: np.ndarray, u_g: np.ndarray) -> None:
    assert u_f.tobytes() == u_g.tobytes()
    assert carried_state(fast) == carried_state(gen)
    lf, lg = fast.last, gen.last
    for field in lf.__dataclass_fields__:
        a, b = getattr(lf, field), getattr(lg, field)
        if isinstance(a, np.ndarray):
            assert a.tobytes() == b.tobytes(), field
        else:
            assert a == b, field
    fi, gi = fast.info(), gen.info()
    assert json.dumps(fi) == json.dumps(gi)
    assert json.dumps(fi) == json.dumps(info_via_last(fast))


def pair(n: int, **kw: Any) -> tuple[FFDLMFACC, FFDLMFACC, list[int]]:
    """Twin controllers: hot path (with a counter of its hand-offs) and general path."""
    fast, gen = paper_mfacc(n, **kw), paper_mfacc(n, **kw)
    handed_off: list[int] = []
    general = fast._checked_step

    def counting(*args: Any) -> np.ndarray:
        handed_off.append(fast.ws.steps)
        return general(*args)

    fast._checked_step = counting  # type: ignore[method-assign]
    fast.fast_path = True  # rebuild the hot path around the counter
    gen.fast_path = False
    return fast, gen, handed_off


def drive(
    fast: FFDLMFACC,
    gen: FFDLMFACC,
    n: int,
    seed: int,
    steps: int,
    ua_mode: str,
    *,
    exact: bool = True,
) -> None:
    """Closed loop on a delayed, quantized plant; both controllers get the same inputs."""
    rng = np.random.default_rng(seed)
    period = np.linspace(2.0, 6.0, n)
    amp = rng.uniform(0.05, 0.8, n)
    y = np.zeros(n)
    q = np.zeros(n)
    latched = np.zeros(n)
    for s in range(steps):
        yd = amp * (1.0 - np.cos(2.0 * np.pi * (s + 1) * T / period))
        yd = yd + rng.normal(scale=0.01, size=n) * (rng.random() < 0.3)
        ua: np.ndarray | None = None
        if ua_mode == "quantized":  # a drive that reports the latched command in 1 mN·m
            ua = latched.copy()
        elif ua_mode == "mixed" and rng.random() < 0.6:
            ua = fast.u_prev + rng.uniform(-0.01, 0.01, n)
            if rng.random() < 0.03:  # far outside the range: empty boxes (spec §4)
                ua = ua + rng.choice([-1.0, 1.0], n) * rng.uniform(0.0, 3.0, n)
        qq = q.copy() if rng.random() < 0.8 else None
        u_f = fast.step(y, yd, q=qq, u_applied=ua)
        u_g = gen.step(y.copy(), yd.copy(), q=qq, u_applied=None if ua is None else ua.copy())
        if exact:
            assert_same_step(fast, gen, u_f, u_g)
        else:
            np.testing.assert_allclose(u_f, u_g, rtol=0, atol=1e-12)
            assert_info_is_last(fast)
            # the twins drift apart by round-off (module docstring): resynchronise
            np.copyto(gen.ws.u_prev, fast.ws.u_prev)
            np.copyto(gen.estimator.a, fast.estimator.a)
            np.copyto(gen.estimator.w, fast.estimator.w)
            gen.estimator.norm2_sq = fast.estimator.norm2_sq
        applied, latched = latched, np.round(u_f * 1000.0) / 1000.0
        y = y + 0.04 * (applied - 0.05 * y) * rng.uniform(0.5, 1.5, n)
        y = np.round((y + rng.normal(scale=0.002, size=n)) / 0.005) * 0.005  # quantized
        q = q + T * y


LIMITS = {
    "paper": {},  # |u| <= 10 N·m, |Δu| <= 0.02 N·m: the amplitude limit does not bind here
    "tight": {"u_min": -0.15, "u_max": 0.25, "du_min": -0.03, "du_max": 0.02},
}


@settings(max_examples=40, deadline=None)
@given(
    n=st.sampled_from([3, 5]),
    delay=st.sampled_from([1, 1, 2]),
    dead_zone=st.sampled_from([0.0, 0.02]),
    qp=st.sampled_from(["hildreth", "clip", "auto"]),
    ua_mode=st.sampled_from(["none", "quantized", "mixed"]),
    limits=st.sampled_from(["paper", "tight"]),
    seed=st.integers(0, 2**32 - 1),
)
def test_delay_hot_path_is_the_general_path_bit_for_bit(
    n: int, delay: int, dead_zone: float, qp: str, ua_mode: str, limits: str, seed: int
) -> None:
    kw: dict[str, Any] = {"qp": qp, "input_delay": delay, "dead_zone": dead_zone}
    fast, gen, handed_off = pair(n, **kw, **LIMITS[limits])
    assert fast._hot is not None and gen._hot is None
    drive(fast, gen, n, seed, 300, ua_mode)
    if ua_mode != "mixed":  # only the first step (y_d(s) unknown) leaves the hot path
        assert handed_off == [0]


@pytest.mark.parametrize("delay", [1, 2])
@pytest.mark.parametrize("ua_mode", ["quantized", "mixed"])
def test_delay_hot_path_long_runs(delay: int, ua_mode: str) -> None:
    # thousands of steps, estimator adapting (no dead zone) and frozen (dead zone)
    for n, dz in ((5, 0.0), (3, 0.05)):
        fast, gen, _ = pair(n, qp="hildreth", input_delay=delay, dead_zone=dz, **LIMITS["tight"])
        drive(fast, gen, n, 1234 + n, 2500, ua_mode)


@pytest.mark.parametrize("n", [3, 5])
@pytest.mark.parametrize("dead_zone", [0.0, 0.05])
@pytest.mark.parametrize("qp", ["clip", "hildreth"])
def test_without_delay_the_box_hot_step_is_the_checked_step_bit_for_bit(
    n: int, dead_zone: float, qp: str
) -> None:
    fast, gen, _ = pair(n, qp=qp, dead_zone=dead_zone)
    drive(fast, gen, n, 7, 1500, "none")


def test_default_session_controller_hot_path_is_bit_identical() -> None:
    cfg = load_config(None)
    fast, gen = build_controller(cfg), build_controller(cfg)
    assert isinstance(fast, FFDLMFACC) and isinstance(gen, FFDLMFACC)
    assert fast.input_delay == 1 and fast._hot is not None
    gen.fast_path = False
    n = fast.n
    amp = np.array(cfg.trajectory.amplitude_rad_s)
    period = np.array(cfg.trajectory.period_s)
    drives = DelayedDrives(np.linspace(0.003, 0.017, n))
    zeros = np.zeros(n)
    far = 0
    for s in range(3000):
        y_next = amp * (1.0 - np.cos(2.0 * np.pi * (s + 1) * T / period))
        obs = Observation(
            s * T, drives.q.copy(), drives.measure(), drives.latched.copy(), zeros, zeros,
            zeros, y_next,
        )  # fmt: skip
        u_f, u_g = fast.update(obs), gen.update(obs)
        assert_same_step(fast, gen, u_f, u_g)
        far += fast.ws.far_at == fast.ws.steps
        drives.command(u_f)
    assert far == 2999  # every step after the first ran on the hot path


def test_switching_paths_mid_run_keeps_the_state() -> None:
    fast, gen, _ = pair(5, qp="hildreth", input_delay=1, dead_zone=0.05)
    rng = np.random.default_rng(3)
    y = np.zeros(5)
    for s in range(600):
        if s % 97 == 0:
            fast.fast_path = not fast.fast_path
        yd = rng.normal(scale=0.3, size=5)
        ua = fast.u_prev + rng.uniform(-1e-3, 1e-3, 5)
        assert_same_step(fast, gen, fast.step(y, yd, u_applied=ua), gen.step(y, yd, u_applied=ua))
        y = 0.9 * y + 0.05 * fast.u_prev + rng.normal(scale=0.01, size=5)
    fast.reset()
    gen.reset()
    assert_same_step(fast, gen, fast.step(y, y), gen.step(y, y))


BAD: tuple[dict[str, Any], ...] = (
    {"y": [0.0, math.nan, 0.0]},
    {"yd": [0.0, 0.0, math.inf]},
    {"y": [1e200, 0.0, 0.0]},
    {"q": [0.0, math.nan, 0.0]},
    {"q": [1e160, 0.0, 0.0]},
    {"ua": [0.0, math.nan, 0.0]},
    {"ua": [0.0, 0.0, 1e200]},
    {"y": [0.0, 0.0]},
    {"yd": [[0.0, 0.0, 0.0]]},
    {"q": [0.0]},
    {"ua": [0.0, 0.0, 0.0, 0.0]},
)


@pytest.mark.filterwarnings("ignore:overflow:RuntimeWarning")
@pytest.mark.parametrize("bad", BAD, ids=[",".join(b) + str(i) for i, b in enumerate(BAD)])
def test_delay_hot_path_rejects_as_the_general_path(bad: dict[str, Any]) -> None:
    fast, gen, _ = pair(3, qp="hildreth", input_delay=1, dead_zone=0.01)
    rng = np.random.default_rng(5)
    for _ in range(5):
        y, yd, q = rng.normal(size=3), rng.normal(size=3), rng.normal(size=3)
        ua = fast.u_prev
        assert_same_step(
            fast, gen, fast.step(y, yd, q=q, u_applied=ua), gen.step(y, yd, q=q, u_applied=ua)
        )
    args = {"y": np.zeros(3), "yd": np.ones(3), "q": np.zeros(3), "ua": fast.u_prev}
    args.update({k: np.array(v, dtype=float) for k, v in bad.items()})
    errors = []
    for c in (fast, gen):
        with pytest.raises(ControlError) as err:
            c.step(args["y"], args["yd"], q=args["q"], u_applied=args["ua"])
        errors.append(str(err.value))
    assert errors[0] == errors[1]
    # nothing changed: the next (valid) step still agrees, with q omitted
    y = rng.normal(size=3)
    assert_same_step(fast, gen, fast.step(y, y), gen.step(y, y))
    assert_same_step(fast, gen, fast.step(y, y), gen.step(y, y))


@pytest.mark.filterwarnings("ignore:overflow:RuntimeWarning", "ignore:invalid:RuntimeWarning")
def test_delay_hot_path_takes_other_inputs_through_the_general_path() -> None:
    fast, gen, handed_off = pair(3, qp="clip", input_delay=1)
    for s in range(6):
        y, yd = [0.1 * s, 0.0, -0.1], [0.2, 0.1 * s, 0.0]  # lists, not arrays
        assert_same_step(fast, gen, fast.step(y, yd), gen.step(y, yd))
    assert handed_off == list(range(6))
    big = np.array([1e151, 0.0, 0.0])  # finite squares, beyond the hot path's check
    assert_same_step(fast, gen, fast.step(big, np.zeros(3)), gen.step(big, np.zeros(3)))


ENVELOPE = Envelope(velocity_min=-0.2, velocity_max=0.2, position_min=-0.25, position_max=0.25)
ROWS_ONLY = Envelope(
    velocity_min=-0.05,
    velocity_max=0.05,
    reference_governor=False,
    velocity_tolerance_rad_s=0.0,
)


@pytest.mark.parametrize(
    "kw",
    [
        {"qp": "hildreth"},
        {"qp": "clip", "dead_zone": 0.02},
        {"qp": "piqp"},
        {"qp": "hildreth", "input_delay": 1, "u_min": -0.1, "u_max": 0.1},
        {"qp": "hildreth", "hildreth_eps0": 1e-12},
        {"qp": "piqp", "envelope": ENVELOPE},
        {"qp": "hildreth", "envelope": ENVELOPE, "input_delay": 1},
        {"qp": "piqp", "envelope": ROWS_ONLY, "on_qp_failure": "clip"},
        {"qp": "hildreth", "envelope": ROWS_ONLY},
    ],
    ids=lambda kw: (
        "-".join(f"{k}={v}" for k, v in kw.items() if k != "envelope")
        + ("-envelope" if "envelope" in kw else "")
    ),
)
def test_info_is_what_last_reports(kw: dict[str, Any]) -> None:
    ctrl = paper_mfacc(3, du_min=-0.05, du_max=0.05, **kw)
    assert_info_is_last(ctrl)  # before the first step
    rng = np.random.default_rng(11)
    y, q = np.zeros(3), np.zeros(3)
    for s in range(400):
        yd = 0.3 * np.sin(0.01 * s + np.arange(3)) + rng.normal(scale=0.05, size=3)
        ua = None
        if s % 3 == 0:
            ua = ctrl.u_prev + rng.normal(scale=0.02, size=3)
            if s % 50 == 0:
                ua = ua + 0.5  # outside: empty boxes for a while (u_max = 0.1 rows)
        u = ctrl.step(y, yd, q=q, u_applied=ua)
        assert_info_is_last(ctrl)
        y = 0.8 * y + 0.5 * u + rng.normal(scale=0.01, size=3)
        q = q + T * y
    ctrl.reset()
    assert_info_is_last(ctrl)


@pytest.mark.parametrize("qp", ["hildreth", "clip"])
@pytest.mark.parametrize("delay", [0, 1])
@pytest.mark.parametrize("steps", [0, 3])
def test_info_returns_fresh_lists(qp: str, delay: int, steps: int) -> None:
    ctrl = paper_mfacc(3, qp=qp, input_delay=delay, dead_zone=0.1)
    for _ in range(steps):
        ctrl.step(np.ones(3), np.zeros(3))
    a, b = ctrl.info(), ctrl.info()
    assert a == b
    lists = [v for v in a.values() if isinstance(v, list)]
    assert len({id(v) for v in lists}) == len(lists)  # no list under two keys
    for key, value in a.items():
        if isinstance(value, list):
            value.append(1.0)  # a consumer editing one record must not change the next
            assert b[key] != value
    assert ctrl.info() == b


def frozen_by_reference(est: PPJMEstimator) -> bool:
    """Whether eq. (23) leaves ψ̂ alone, decided as the estimator did before its short
    cut: ΔH = 0, or (dead zone) nothing left of g after the numpy dead zone."""
    h = est.h
    if float(h.dot(h)) == 0.0:
        return True
    if not (est.dead_zone > 0).any():
        return False
    g = est.v.dot(est.a)
    return not np.maximum(np.abs(g) - est.dead_zone, 0.0).any()


@settings(max_examples=300, deadline=None)
@given(
    st.integers(1, 6),
    st.integers(0, 2**32 - 1),
    st.sampled_from(["at", "below", "above", "zero_h", "random", "no_dead_zone"]),
)
def test_dead_zone_freeze_decision_is_exact(n: int, seed: int, where: str) -> None:
    rng = np.random.default_rng(seed)
    dz = rng.uniform(0.0, 0.2, n) * (rng.random(n) < 0.8)
    dz[0] = rng.uniform(0.0, 0.2)
    if where == "no_dead_zone":
        dz[:] = 0.0
    est = PPJMEstimator(n, dead_zone=dz)
    # ψ̂ = I: g = Δy(s) - Δy(s-1) - Δu(s-1). With Δy(s-1) = 0, Δy_i(s) = Δu_i(s-1) for
    # i > 0 and Δu_0(s-1) = 0: g_i = 0 for i > 0 and g_0 = Δy_0(s) exactly, which is
    # put on, just inside or just outside the dead zone δ_0
    du_prev = rng.uniform(-1e-3, 1e-3, n)
    du_prev[0] = 0.0
    dy = du_prev.copy()
    d0 = float(dz[0])
    dy[0] = {
        "at": d0,
        "below": math.nextafter(d0, 0.0),
        "above": math.nextafter(d0, 1.0),
        "zero_h": d0,
        "random": float(rng.normal(scale=0.2)),
        "no_dead_zone": float(rng.normal(scale=0.2)),
    }[where] * rng.choice([-1.0, 1.0])
    if where == "zero_h":
        du_prev[:] = 0.0
        dy[1:] = 0.0
        dy[0] = 2.0 * d0 + 1.0  # outside, but ΔH = 0: no update either
    est.dy_prev[:], est.du_prev[:], est.dy[:] = 0.0, du_prev, dy
    frozen = frozen_by_reference(est)
    before, version = est.a.tobytes(), est.version
    est.update_in_place()
    assert (est.version == version) == frozen
    if frozen:
        assert est.a.tobytes() == before
        assert not est.reset1 and not est.reset2
    if where in ("at", "below"):
        assert frozen
    if where == "above":
        assert frozen == (not du_prev.any())  # ΔH = 0 for n = 1


@settings(max_examples=300, deadline=None)
@given(
    st.integers(1, 6),
    st.integers(0, 2**32 - 1),
    st.sampled_from([1, 2, 20]),
    st.sampled_from([1e-9, 1e-3, 0.01, 0.5]),
    st.sampled_from(["random", "inside", "tie", "tiny"]),
)
def test_scalar_sweep_count_is_algorithm_1s(
    n: int, seed: int, iter_max: int, eps0: float, kind: str
) -> None:
    rng = np.random.default_rng(seed)
    x_unc = rng.normal(scale=0.05, size=n) * rng.choice([1e-6, 1e-3, 1.0], n)
    lb, ub = -rng.uniform(0.0, 0.05, n), rng.uniform(0.0, 0.05, n)
    if kind == "inside":
        x_unc = np.clip(x_unc, lb, ub)
    elif kind == "tie":  # ||x_unc - x_clip|| = eps0 up to round-off: the numpy decision
        x_unc = np.clip(x_unc, lb, ub)
        x_unc[0] = ub[0] + eps0
    elif kind == "tiny":  # squares that underflow
        x_unc = np.clip(x_unc, lb, ub)
        x_unc[0] = ub[0] + 1e-170
    x_clip = np.clip(x_unc, lb, ub)
    expected = hildreth_box_sweeps(x_unc, x_clip, iter_max, eps0)
    got = hildreth_box_sweeps_list(x_unc.tolist(), x_clip.tolist(), iter_max, eps0)
    assert got == expected
    res = HildrethSolver(iter_max=iter_max, eps0=eps0).solve(
        np.eye(n), -x_unc, np.zeros((0, n)), np.zeros(0), x_lb=lb, x_ub=ub
    )
    if kind != "tie":  # at the tie Algorithm 1's own round-off decides
        assert got == (res.iterations, res.status)
    assert got[1] in (QPStatus.SOLVED, QPStatus.MAX_ITER)


def test_scalar_sweep_count_defers_to_numpy_near_the_threshold(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    # a BLAS that sums in another order (or with FMA) may round ||x_unc - x_clip||²
    # to the other side of eps0²: there the numpy version decides
    from exo_hil.control import qp

    calls: list[int] = []

    def spy(x_unc: np.ndarray, x_clip: np.ndarray, iter_max: int, eps0: float) -> Any:
        calls.append(1)
        return hildreth_box_sweeps(x_unc, x_clip, iter_max, eps0)

    monkeypatch.setattr(qp, "hildreth_box_sweeps", spy)
    eps0 = 0.01
    x_clip = [0.02, -0.01, 0.0]
    near = [0.02 + eps0 * 0.6, -0.01 - eps0 * 0.8, 0.0]  # ||d|| = eps0 up to round-off
    far = [0.02 + eps0 * 2.0, -0.01, 0.0]
    assert qp.hildreth_box_sweeps_list(near, x_clip, 20, eps0) == hildreth_box_sweeps(
        np.array(near), np.array(x_clip), 20, eps0
    )
    assert calls == [1]
    assert qp.hildreth_box_sweeps_list(far, x_clip, 20, eps0) == (2, QPStatus.SOLVED)
    assert qp.hildreth_box_sweeps_list(x_clip, x_clip, 20, eps0) == (0, QPStatus.SOLVED)
    assert calls == [1]


@settings(max_examples=25, deadline=None)
# the hot box step's amplitude margin went stale across checked steps (u beyond U_max)
@example(n=5, delay=0, alpha=1.0, deadband=0.0, ua_mode="mixed", seed=250, order=1,
         scope="all", carry=False)  # fmt: skip
@given(
    n=st.sampled_from([3, 5]),
    delay=st.sampled_from([0, 1, 2]),
    alpha=st.sampled_from([1.0, 0.3]),
    deadband=st.sampled_from([0.0, 0.004]),
    ua_mode=st.sampled_from(["none", "quantized", "mixed"]),
    seed=st.integers(0, 2**32 - 1),
    order=st.sampled_from([1, 2]),
    scope=st.sampled_from(["all", "increments"]),
    carry=st.booleans(),
)
def test_velocity_filter_and_deadband_keep_hot_and_checked_steps_identical(
    n: int,
    delay: int,
    alpha: float,
    deadband: float,
    ua_mode: str,
    seed: int,
    order: int,
    scope: str,
    carry: bool,
) -> None:
    kw: dict[str, Any] = {"qp": "hildreth", "input_delay": delay, "dead_zone": 0.02}
    kw.update(velocity_filter_order=order, velocity_filter_scope=scope, du_deadband_carry=carry)
    fast, gen, _ = pair(n, velocity_filter=alpha, du_deadband=deadband, **kw, **LIMITS["tight"])
    # without a delay, an empty box ("mixed" reports far outside the range) is committed
    # as u - u(s-1) on the checked step and as Θ* on the hot one: the twins then agree
    # to round-off only (found by this test: n=3, delay=0, mixed, seed=189)
    drive(fast, gen, n, seed, 200, ua_mode, exact=not (delay == 0 and ua_mode == "mixed"))


@settings(max_examples=30, deadline=None)
@given(
    n=st.sampled_from([1, 3, 5]),
    delay=st.sampled_from([0, 1]),
    width=st.floats(1e-4, 0.02),
    seed=st.integers(0, 2**32 - 1),
)
def test_deadband_applies_no_increment_smaller_than_its_width(
    n: int, delay: int, width: float, seed: int
) -> None:
    # the applied increment is 0 or at least the width (or pinned to the box's bound
    # when the box excludes 0), and the command stays in the box
    ctrl = paper_mfacc(n, input_delay=delay, du_deadband=width, **LIMITS["tight"])
    rng = np.random.default_rng(seed)
    u_prev = ctrl.u_prev
    for s in range(150):
        ua = u_prev + rng.uniform(-0.02, 0.02, n) if rng.random() < 0.3 else None
        base = u_prev if ua is None else ua
        u = ctrl.step(rng.normal(scale=0.2, size=n), rng.normal(scale=0.3, size=n), u_applied=ua)
        du = u - base
        lb = np.maximum(ctrl.limits.du_min, ctrl.limits.u_min - base)
        ub = np.minimum(ctrl.limits.du_max, ctrl.limits.u_max - base)
        assert ((du >= lb - 1e-12) | ctrl.last.empty_box).all()
        assert ((du <= ub + 1e-12) | ctrl.last.empty_box).all()
        on_bound = (np.abs(du - lb) < 1e-12) | (np.abs(du - ub) < 1e-12) | ctrl.last.empty_box
        assert ((du == 0.0) | (np.abs(du) >= width * (1 - 1e-9)) | on_bound).all(), s
        u_prev = u


def test_velocity_filter_is_a_first_order_lowpass_and_skips_rejected_inputs() -> None:
    alpha = 0.25
    filt = paper_mfacc(2, velocity_filter=alpha, qp="clip")
    # the filtered law equals the unfiltered one fed the filtered velocity
    plain = paper_mfacc(2, qp="clip")
    rng = np.random.default_rng(4)
    y_f = None
    for _ in range(50):
        y = rng.normal(scale=0.2, size=2)
        yd = rng.normal(scale=0.2, size=2)
        y_f = y.copy() if y_f is None else y_f + alpha * (y - y_f)
        with pytest.raises(ControlError, match="y_ref_next"):
            filt.step(y, np.array([np.nan, 0.0]))  # rejected: the filter must not move
        assert filt.step(y, yd).tobytes() == plain.step(y_f, yd).tobytes()
    with pytest.raises(ControlError, match="velocity_filter"):
        paper_mfacc(2, velocity_filter=0.0)
    with pytest.raises(ControlError, match="du_deadband"):
        paper_mfacc(2, du_deadband=-1.0)


@pytest.mark.parametrize("direction", [-1.0, 1.0])
def test_hot_box_step_keeps_the_amplitude_limit_after_checked_steps(direction: float) -> None:
    # Hot steps far from the range, then an empty box (a reported u beyond the range)
    # takes the checked step until u is back inside; the next hot steps must clip into
    # [U_min, U_max] again: their cached amplitude margin is from before u moved.
    lim = LIMITS["tight"]
    ctrl = paper_mfacc(1, qp="hildreth", **lim)
    assert ctrl.fast_path
    want = np.array([direction * 5.0])  # a demand that rides the rate limit outward
    for _ in range(3):
        ctrl.step(np.zeros(1), np.zeros(1))  # hot, u near 0: a wide margin
    bound = lim["u_max"] if direction > 0 else lim["u_min"]
    ctrl.step(np.zeros(1), want, u_applied=np.array([bound + direction * 0.05]))
    assert ctrl.last.empty_box.all()
    for _ in range(20):
        u = ctrl.step(np.zeros(1), want)
        if not ctrl.last.empty_box.any():
            assert lim["u_min"] <= u[0] <= lim["u_max"], u
