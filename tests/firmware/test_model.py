"""The anthropometric model: shipped URDFs, documented numbers, gravity against pybullet."""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET

import numpy as np
import pytest

from firmware_sim.models import anthropometry as am
from firmware_sim.params import PlantParams


@pytest.mark.parametrize("n", [3, 5])
@pytest.mark.parametrize("variant", am.VARIANTS)
def test_shipped_urdf_equals_generator(n: int, variant: str) -> None:
    shipped = am.shipped_urdf_path(n, variant).read_text(encoding="utf-8")
    assert shipped == am.generate_urdf(n, variant=variant)


@pytest.mark.parametrize("variant", am.VARIANTS)
def test_urdf_is_a_serial_chain(variant: str) -> None:
    root = ET.fromstring(am.generate_urdf(5, variant=variant))
    joints = root.findall("joint")
    assert [j.get("name") for j in joints] == list(am.JOINT_NAMES)
    kinds = {j.get("type") for j in joints}
    assert kinds == ({"continuous"} if variant == "paper" else {"revolute"})
    parents = [j.find("parent").get("link") for j in joints]  # type: ignore[union-attr]
    children = [j.find("child").get("link") for j in joints]  # type: ignore[union-attr]
    assert parents[1:] == children[:-1] and parents[0] == "base"


def test_masses_match_winter_table() -> None:
    body = 80.0
    links = am.arm_model(5, body_mass_kg=body, body_height_m=1.80)
    exo = am.EXO_PARTS
    expect = [
        exo["shoulder"].mass_kg,
        0.028 * body + exo["upper_arm"].mass_kg,
        0.016 * body + exo["forearm"].mass_kg,
        exo["wrist"].mass_kg,
        0.006 * body + exo["hand"].mass_kg,
    ]
    assert [ln.mass_kg for ln in links] == pytest.approx(expect, rel=1e-8)
    three = am.arm_model(3, body_mass_kg=body, body_height_m=1.80)
    assert sum(ln.mass_kg for ln in three) == pytest.approx(sum(expect), rel=1e-8)


def test_lengths_and_inertia_from_table() -> None:
    h, m = 1.75, 75.0
    seg = am.segment_lengths(h)
    assert (seg.upper_arm_m, seg.forearm_m, seg.hand_m) == pytest.approx(
        (0.186 * h, 0.146 * h, 0.108 * h)
    )
    links = am.arm_model(5, body_mass_kg=m, body_height_m=h)
    assert links[2].origin_xyz[2] == pytest.approx(-seg.upper_arm_m)
    assert links[3].origin_xyz[2] == pytest.approx(-seg.forearm_m)
    # Human-only check through a model without exoskeleton parts is not exposed; check
    # the upper-arm composite COM by hand instead.
    h_m, e_m = 0.028 * m, am.EXO_PARTS["upper_arm"].mass_kg
    z = -(h_m * 0.436 * seg.upper_arm_m + e_m * 0.6 * seg.upper_arm_m) / (h_m + e_m)
    assert links[1].com_m[2] == pytest.approx(z, rel=1e-8)
    # Transverse inertia about the COM: parallel axis over the two parts.
    kt = 0.322 * seg.upper_arm_m
    part = am.EXO_PARTS["upper_arm"]
    i_exo = e_m * (3 * 0.025**2 + part.length_m**2) / 12  # type: ignore[operator]
    zh, ze = -0.436 * seg.upper_arm_m, -0.6 * seg.upper_arm_m
    yh, ye = 0.0, -part.lateral_m
    cy = (h_m * yh + e_m * ye) / (h_m + e_m)
    ixx = (
        h_m * kt**2
        + i_exo
        + h_m * ((yh - cy) ** 2 + (zh - z) ** 2)
        + e_m * ((ye - cy) ** 2 + (ze - z) ** 2)
    )
    assert links[1].inertia[0] == pytest.approx(ixx, rel=1e-7)


def test_realistic_limits_are_human_rom() -> None:
    links = am.arm_model(5, variant="realistic")
    for ln in links:
        assert ln.limits_rad == pytest.approx(am.HUMAN_ROM_RAD[ln.joint])
    assert all(ln.limits_rad is None for ln in am.arm_model(5, variant="paper"))


POSES = [
    [math.pi / 2, 0.0, 0.0, 0.0, 0.0],
    [0.7, 0.3, 1.0, 0.2, 0.4],
    [-0.4, 1.2, 2.0, -0.8, -0.6],
    [2.5, -0.3, 0.5, 1.0, 1.0],
]


@pytest.mark.parametrize("q", POSES)
def test_static_hold_matches_analytic_gravity(q: list[float]) -> None:
    from firmware_sim.plant import Plant

    params = PlantParams(arm_support=0.0, joint_damping_nm_s=(0.0,) * 5)
    plant = Plant(params, 5, period_s=0.001, q0=q)
    try:
        g = am.gravity_torque(plant.links, q, params.gravity_m_s2)
        pb = np.asarray(plant.inverse_dynamics(q, [0.0] * 5, [0.0] * 5))
        big = np.abs(g) > 0.05
        assert np.allclose(pb[big], g[big], rtol=0.01)
        assert np.allclose(pb, g, atol=1e-3)
        for _ in range(500):  # holding with G(q) keeps the arm still
            plant.step(list(g))
        assert np.allclose(plant.q, q, atol=1e-4)
    finally:
        plant.close()


def test_arm_support_scales_gravity() -> None:
    from firmware_sim.plant import Plant

    q = POSES[0]
    plant = Plant(PlantParams(arm_support=0.8), 5, period_s=0.001, q0=q)
    try:
        pb = plant.inverse_dynamics(q, [0.0] * 5, [0.0] * 5)
        full = am.gravity_torque(plant.links, q, 9.81)
        assert pb[0] == pytest.approx(0.2 * full[0], rel=0.01)
    finally:
        plant.close()


def test_paper_trajectories_feasible_with_default_support() -> None:
    """|G| + payload + peak inertial torque stays under 10 N·m on the default model."""
    params = PlantParams()
    links = am.arm_model(5)
    g_eff = params.gravity_m_s2 * (1 - params.arm_support)
    worst = 0.0
    for q1 in np.linspace(-math.pi, math.pi, 9):
        for q2 in np.linspace(-math.pi, math.pi, 9):
            for q3 in np.linspace(0, math.pi, 3):
                worst = max(worst, abs(am.gravity_torque(links, [q1, q2, q3, 0, 0], g_eff)[0]))
    assert worst < 4.0
    assert worst + 5.0 < 10.0  # Example 2 payload on the shoulder still fits
    unsupported = max(abs(am.gravity_torque(links, [math.pi / 2, 0, 0, 0, 0], 9.81)[0]), 0)
    assert unsupported > 10.0  # why the support is needed


C = (math.pi / 24, math.pi / 8, math.pi / 12, math.pi / 12, math.pi / 4)
P = (6.0, 5.0, 4.0, 3.0, 2.0)


def _paper_torques(n: int, support: float) -> np.ndarray:
    """Inverse dynamics + damping + default drive friction along the paper trajectory."""
    from firmware_sim.plant import Plant

    plant = Plant(PlantParams(arm_support=support), n, period_s=0.001)
    out = []
    try:
        for k in range(0, 20001, 10):
            t = k * 0.001
            w = [2 * math.pi / P[i] for i in range(n)]
            q = [C[i] * t - C[i] / w[i] * math.sin(w[i] * t) for i in range(n)]
            dq = np.array([C[i] * (1 - math.cos(w[i] * t)) for i in range(n)])
            ddq = [C[i] * w[i] * math.sin(w[i] * t) for i in range(n)]
            tau = np.asarray(plant.inverse_dynamics(q, dq.tolist(), ddq))
            out.append(tau + 0.05 * dq + 0.05 * np.tanh(dq / 0.01) + 0.02 * dq)
    finally:
        plant.close()
    return np.array(out)


@pytest.mark.parametrize("n", [3, 5])
def test_paper_trajectory_needs_support_and_fits_with_it(n: int) -> None:
    supported = _paper_torques(n, 0.8)
    assert np.abs(supported).max() < 3.0  # |u| <= 10 with room for the 5 N·m payload
    assert np.abs(np.diff(supported, axis=0)).max() / 10 < 0.005  # per 1 ms: << 0.02
    assert np.abs(_paper_torques(n, 0.0)).max() > 10.0  # infeasible without support


def test_import_does_not_load_pybullet() -> None:
    import subprocess
    import sys

    code = (
        "import sys, firmware_sim, firmware_sim.exoskeleton, firmware_sim.params; "
        "import firmware_sim.models.anthropometry; "
        "assert 'pybullet' not in sys.modules, 'pybullet imported'"
    )
    subprocess.run([sys.executable, "-c", code], check=True)


@pytest.mark.parametrize("n", [3, 5])
def test_serial_chain_parser_of_the_controller_reads_it(n: int) -> None:
    urdf = pytest.importorskip("exo_hil.control.urdf")
    model = urdf.parse_urdf(am.generate_urdf(n))
    assert len(model.joints) == n
