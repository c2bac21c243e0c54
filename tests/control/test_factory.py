"""The runtime seam: Controller protocol, Observation, make_controller."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from exo_hil.control import (
    CONTROLLER_NAMES,
    ActuatorLimits,
    Controller,
    Envelope,
    Observation,
    load_urdf,
    make_controller,
)
from exo_hil.errors import ControlError

LIMITS = {"du_min": -0.02, "du_max": 0.02, "u_min": -10.0, "u_max": 10.0}
MODEL = load_urdf(Path(__file__).parent / "data" / "three_link.urdf")


def obs(t: float, u_applied: np.ndarray | None, rng: np.random.Generator) -> Observation:
    q, dq, qr, dqr, ddqr, dqn = rng.normal(scale=0.3, size=(6, 3))
    return Observation(
        t_s=t,
        q_rad=q,
        dq_rad_s=dq,
        u_applied_nm=u_applied,
        q_ref_rad=qr,
        dq_ref_rad_s=dqr,
        ddq_ref_rad_s2=ddqr,
        dq_ref_next_rad_s=dqn,
    )


@pytest.mark.parametrize("name", CONTROLLER_NAMES)
def test_every_controller_obeys_protocol_and_box(name: str) -> None:
    model = MODEL if name == "asmc" else None
    ctrl = make_controller(name, 3, {}, limits=LIMITS, model=model)
    assert isinstance(ctrl, Controller)
    assert ctrl.n == 3
    rng = np.random.default_rng(5)
    ua = np.zeros(3)
    for k in range(20):
        u = ctrl.update(obs(k * 1e-3, ua, rng))
        assert u.shape == (3,) and np.isfinite(u).all()
        assert (np.abs(u - ua) <= 0.02 + 1e-12).all() and (np.abs(u) <= 10.0 + 1e-12).all()
        ua = 0.5 * u  # the drives applied less than asked
    info = ctrl.info()
    assert info["controller"] == name
    json.dumps(info)
    ctrl.reset()


def test_mfacc_params_and_envelope() -> None:
    ctrl = make_controller(
        "mfacc",
        3,
        {"gamma": [255.0, 105.0, 51.0], "qp": "auto"},
        limits=ActuatorLimits.build(3, **LIMITS),
        envelope=Envelope(velocity_min=-1.0, velocity_max=1.0),
    )
    rng = np.random.default_rng(0)
    ctrl.update(obs(0.0, None, rng))
    assert ctrl.info()["backend"] == "piqp"


def test_factory_errors() -> None:
    with pytest.raises(ControlError, match=r"mfacc.*mfac.*observer-mfac.*asmc"):
        make_controller("pid", 3, {}, limits=LIMITS)
    with pytest.raises(ControlError, match=r"unknown parameter\(s\) \['gain'\]"):
        make_controller("mfac", 3, {"gain": 1.0}, limits=LIMITS)
    with pytest.raises(ControlError, match="model"):
        make_controller("asmc", 3, {}, limits=LIMITS)
    with pytest.raises(ControlError, match="n = 5"):
        make_controller("asmc", 5, {}, limits=LIMITS, model=MODEL)
    with pytest.raises(ControlError, match="no model"):
        make_controller("mfacc", 3, {}, limits=LIMITS, model=MODEL)
    with pytest.raises(ControlError, match="missing"):
        make_controller("mfacc", 3, {}, limits={"u_min": -1.0})
    with pytest.raises(ControlError, match="envelope only"):
        make_controller("mfac", 3, {}, limits=LIMITS, envelope=Envelope())
    with pytest.raises(ControlError, match="own arguments"):
        make_controller("mfac", 3, {"u_max": 3.0}, limits=LIMITS)


def test_update_rejects_bad_observation() -> None:
    ctrl = make_controller("mfacc", 3, {}, limits=LIMITS)
    bad = Observation(
        0.0,
        np.zeros(3),
        np.array([0.0, np.nan, 0.0]),
        None,
        np.zeros(3),
        np.zeros(3),
        np.zeros(3),
        np.zeros(3),
    )
    with pytest.raises(ControlError, match="NaN"):
        ctrl.update(bad)
