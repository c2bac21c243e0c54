"""The exoskeleton-and-arm model: rigid-body parameters from anthropometric tables.

Human segments follow Winter, *Biomechanics and Motor Control of Human Movement*,
4th ed. (Wiley, 2009), Table 4.1 (segment mass as a fraction of body mass, centre of
mass as a fraction of segment length from the proximal joint, radius of gyration about
the centre of mass as a fraction of segment length) and Fig. 4.1 (segment lengths as
fractions of body height). Exoskeleton links are plausible values for a light
carbon/aluminium device with its drives (see ``README.md`` next to this file).

The model is a serial chain of revolute joints, one link per joint, all frames
aligned with the world at q = 0 (arm hanging down, palm forward; x forward, y left,
z up; a right arm). With n = 3 the forearm, wrist unit and hand are lumped rigidly
into the third link (pronation and wrist at 0). With n = 8 the chain starts at the
sterno-clavicular joint: shoulder-girdle protraction and elevation move the
glenohumeral centre, which then has three joints (flexion, abduction, internal
rotation), followed by the 5-DOF model's elbow, pronation and wrist.

Pure Python: nothing here imports pybullet; ``numpy`` only for the analytic gravity.
"""

from __future__ import annotations

import importlib.resources
import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import numpy.typing as npt

Vec3 = tuple[float, float, float]
Inertia = tuple[float, float, float, float, float, float]  # ixx, ixy, ixz, iyy, iyz, izz

VARIANTS = ("paper", "realistic")
#: joint counts that have a model
JOINT_COUNTS = (3, 5, 8)
#: the 5-DOF model's joints (the paper's Example 3)
JOINT_NAMES = (
    "shoulder_flexion",
    "shoulder_abduction",
    "elbow_flexion",
    "forearm_pronation",
    "wrist_flexion",
)
#: the 8-DOF model's joints: the shoulder girdle (sterno-clavicular joint, in the ISB
#: order: protraction about the vertical axis first), the glenohumeral joint, then
#: the 5-DOF model's elbow, forearm and wrist
JOINT_NAMES_8 = (
    "shoulder_protraction",
    "shoulder_elevation",
    "shoulder_flexion",
    "shoulder_abduction",
    "shoulder_rotation",
    "elbow_flexion",
    "forearm_pronation",
    "wrist_flexion",
)
DEFAULT_BODY_MASS_KG = 75.0
DEFAULT_BODY_HEIGHT_M = 1.75
DEFAULT_DAMPING_NM_S = 0.05


@dataclass(frozen=True)
class SegmentRow:
    """One row of Winter (2009) Table 4.1 with the Fig. 4.1 length fraction."""

    mass_fraction: float  #: segment mass / body mass
    com_fraction: float  #: COM distance from the proximal joint / segment length
    gyration_fraction: float  #: radius of gyration about the COM / segment length
    length_fraction: float  #: segment length / body height


#: Winter (2009) Table 4.1 and Fig. 4.1.
WINTER_2009: dict[str, SegmentRow] = {
    "upper_arm": SegmentRow(0.028, 0.436, 0.322, 0.186),
    "forearm": SegmentRow(0.016, 0.430, 0.303, 0.146),
    "hand": SegmentRow(0.006, 0.506, 0.297, 0.108),
}
#: Longitudinal radius of gyration / length (not in Winter; a solid cylinder of
#: radius ≈ 0.14 L gives 0.1 L). An assumption, documented in README.md.
LONGITUDINAL_GYRATION_FRACTION = 0.10
#: Sterno-clavicular joint to glenohumeral centre / body height (8-DOF model; not in
#: Winter: half of Fig. 4.1's 0.259 H shoulder width less the SC joint's distance from
#: the midline and the GH centre's from the acromion). An assumption, see README.md.
GIRDLE_LENGTH_FRACTION = 0.10


@dataclass(frozen=True)
class ExoPart:
    """A rigid exoskeleton part carried by a link: mass and COM along the segment."""

    mass_kg: float
    com_fraction: float  #: COM along the segment, fraction of its length (0 at the joint)
    lateral_m: float  #: COM offset along -y (the lateral side of a right arm)
    length_m: float | None  #: tube length for the inertia (None: compact, r = 0.04 m)
    along: str = "z"  #: the segment's direction: "z" (down the arm) or "y" (lateral)


#: Exoskeleton parts per link (assumptions; README.md gives the reasoning).
EXO_PARTS: dict[str, ExoPart] = {
    "shoulder": ExoPart(0.8, 0.0, 0.08, None),  # shoulder bracket with the abduction drive
    "upper_arm": ExoPart(0.9, 0.6, 0.05, 0.3),  # tube, cuff, elbow drive near the elbow
    "forearm": ExoPart(0.5, 0.5, 0.04, 0.25),  # tube, cuff, pronation ring
    "wrist": ExoPart(0.35, 0.0, 0.0, None),  # wrist drive unit at the wrist axis
    "hand": ExoPart(0.1, 0.3, 0.0, 0.1),  # hand interface (grip)
    # 8-DOF model only: the shoulder girdle and the upper-arm rotation
    "sc_drive": ExoPart(0.6, 0.0, 0.0, None),  # elevation drive at the SC joint
    "girdle_beam": ExoPart(0.5, 0.5, 0.0, 0.175, "y"),  # beam from the SC joint to the GH centre
    "flexion_drive": ExoPart(0.6, 1.0, 0.05, None, "y"),  # flexion drive outside the GH centre
    "rotation_ring": ExoPart(0.7, 0.25, 0.06, None),  # rotation drive, open bearing ring
}

#: Range of motion of the realistic variant [rad] (typical adult active ROM:
#: shoulder flexion -60°..180°, abduction -30°..180°, elbow 0°..150°,
#: pronation/supination ±80°, wrist flexion/extension -70°..80°).
HUMAN_ROM_RAD: dict[str, tuple[float, float]] = {
    "shoulder_flexion": (math.radians(-60), math.radians(180)),
    "shoulder_abduction": (math.radians(-30), math.radians(180)),
    "elbow_flexion": (0.0, math.radians(150)),
    "forearm_pronation": (math.radians(-80), math.radians(80)),
    "wrist_flexion": (math.radians(-70), math.radians(80)),
    # 8-DOF model only
    "shoulder_protraction": (math.radians(-25), math.radians(25)),
    "shoulder_elevation": (math.radians(-10), math.radians(40)),
    "shoulder_rotation": (math.radians(-90), math.radians(70)),
}


@dataclass(frozen=True)
class LinkParams:
    """A joint and the link it moves: what a simple URDF parser reads back.

    ``origin_xyz``/``origin_rpy`` place the joint frame in the parent link's frame;
    ``com_m`` and ``inertia`` (about the COM, link-frame axes) describe the link.
    ``limits_rad`` is None for a continuous joint.
    """

    joint: str
    parent: str
    child: str
    origin_xyz: Vec3
    origin_rpy: Vec3
    axis: Vec3
    mass_kg: float
    com_m: Vec3
    inertia: Inertia
    limits_rad: tuple[float, float] | None
    damping_nm_s: float


@dataclass(frozen=True)
class SegmentLengths:
    """Human segment lengths [m] for a body height."""

    upper_arm_m: float
    forearm_m: float
    hand_m: float
    girdle_m: float  #: SC joint to GH centre (8-DOF model), :data:`GIRDLE_LENGTH_FRACTION`


def segment_lengths(body_height_m: float = DEFAULT_BODY_HEIGHT_M) -> SegmentLengths:
    """Segment lengths from Winter's height fractions."""
    w = WINTER_2009
    return SegmentLengths(
        w["upper_arm"].length_fraction * body_height_m,
        w["forearm"].length_fraction * body_height_m,
        w["hand"].length_fraction * body_height_m,
        GIRDLE_LENGTH_FRACTION * body_height_m,
    )


def joint_names(n_joints: int) -> tuple[str, ...]:
    """The joints of the ``n_joints``-DOF model, proximal to distal."""
    if n_joints == 8:
        return JOINT_NAMES_8
    if n_joints in (3, 5):
        return JOINT_NAMES[:n_joints]
    raise ValueError(f"n_joints: expected one of 3, 5, 8, got {n_joints}")


@dataclass(frozen=True)
class _Body:
    mass: float
    com: npt.NDArray[np.float64]
    inertia: npt.NDArray[np.float64]  # 3x3 about the COM


def _human(name: str, body_mass_kg: float, length_m: float, z0: float) -> _Body:
    row = WINTER_2009[name]
    m = row.mass_fraction * body_mass_kg
    kt = row.gyration_fraction * length_m
    kl = LONGITUDINAL_GYRATION_FRACTION * length_m
    com = np.array([0.0, 0.0, z0 - row.com_fraction * length_m])
    return _Body(m, com, np.diag([m * kt * kt, m * kt * kt, m * kl * kl]))


def _exo(name: str, seg_len_m: float, z0: float) -> _Body:
    part = EXO_PARTS[name]
    m = part.mass_kg
    if part.length_m is None:
        r = 0.04
        inertia = np.eye(3) * (0.4 * m * r * r)
    else:
        r, ell = 0.025, part.length_m
        it = m * (3 * r * r + ell * ell) / 12.0
        axial = 0.5 * m * r * r
        inertia = np.diag([it, axial, it] if part.along == "y" else [it, it, axial])
    if part.along == "y":  # a lateral part: along -y from the joint
        com = np.array([0.0, -part.lateral_m - part.com_fraction * seg_len_m, z0])
    else:
        com = np.array([0.0, -part.lateral_m, z0 - part.com_fraction * seg_len_m])
    return _Body(m, com, inertia)


def _combine(bodies: Sequence[_Body]) -> _Body:
    m = sum(b.mass for b in bodies)
    com = sum((b.mass * b.com for b in bodies), np.zeros(3)) / m
    inertia = np.zeros((3, 3))
    for b in bodies:
        d = b.com - com
        inertia += b.inertia + b.mass * (float(d @ d) * np.eye(3) - np.outer(d, d))
    return _Body(m, com, inertia)


def _r(x: float) -> float:
    """Round to 9 significant digits, so that URDF text and parameters agree exactly."""
    return float(f"{x:.9g}")


def _link(
    joint: str,
    parent: str,
    child: str,
    xyz: Vec3,
    axis: Vec3,
    body: _Body,
    limits: tuple[float, float] | None,
    damping: float,
) -> LinkParams:
    i = body.inertia
    return LinkParams(
        joint=joint,
        parent=parent,
        child=child,
        origin_xyz=(_r(xyz[0]), _r(xyz[1]), _r(xyz[2])),
        origin_rpy=(0.0, 0.0, 0.0),
        axis=axis,
        mass_kg=_r(body.mass),
        com_m=(_r(body.com[0]), _r(body.com[1]), _r(body.com[2])),
        inertia=(
            _r(i[0, 0]),
            _r(i[0, 1]),
            _r(i[0, 2]),
            _r(i[1, 1]),
            _r(i[1, 2]),
            _r(i[2, 2]),
        ),
        limits_rad=None if limits is None else (_r(limits[0]), _r(limits[1])),
        damping_nm_s=_r(damping),
    )


def arm_model(
    n_joints: int = 5,
    *,
    body_mass_kg: float = DEFAULT_BODY_MASS_KG,
    body_height_m: float = DEFAULT_BODY_HEIGHT_M,
    variant: str = "paper",
    joint_damping_nm_s: float | Sequence[float] = DEFAULT_DAMPING_NM_S,
) -> tuple[LinkParams, ...]:
    """Nominal rigid-body parameters of the exoskeleton worn on the arm.

    Parameters
    ----------
    n_joints
        3 (shoulder flexion, shoulder abduction, elbow), 5 (+ pronation, wrist) or 8
        (shoulder-girdle protraction and elevation, shoulder flexion, abduction and
        internal rotation, elbow, pronation, wrist: :data:`JOINT_NAMES_8`).
    variant
        ``"paper"``: continuous joints (no end stops); ``"realistic"``: revolute
        joints with the human range of motion :data:`HUMAN_ROM_RAD` as end stops.
    joint_damping_nm_s
        Viscous joint damping [N·m·s/rad], a scalar or one value per joint.
    """
    if n_joints not in JOINT_COUNTS:
        raise ValueError(f"n_joints: expected one of 3, 5, 8, got {n_joints}")
    if variant not in VARIANTS:
        raise ValueError(f"variant: expected one of {', '.join(VARIANTS)}, got {variant!r}")
    damping = (
        [float(joint_damping_nm_s)] * n_joints
        if isinstance(joint_damping_nm_s, int | float)
        else [float(d) for d in joint_damping_nm_s]
    )
    if len(damping) != n_joints:
        raise ValueError(f"joint_damping_nm_s: expected {n_joints} values, got {len(damping)}")
    seg = segment_lengths(body_height_m)
    ua, fa, hd = seg.upper_arm_m, seg.forearm_m, seg.hand_m
    m = body_mass_kg

    def lim(name: str) -> tuple[float, float] | None:
        return HUMAN_ROM_RAD[name] if variant == "realistic" else None

    shoulder = _combine([_exo("shoulder", 0.0, 0.0)])
    upper = _combine([_human("upper_arm", m, ua, 0.0), _exo("upper_arm", ua, 0.0)])
    forearm_parts = [_human("forearm", m, fa, 0.0), _exo("forearm", fa, 0.0)]
    wrist = _combine([_exo("wrist", 0.0, 0.0)])
    hand = _combine([_human("hand", m, hd, 0.0), _exo("hand", hd, 0.0)])
    names = joint_names(n_joints)
    x_minus: Vec3 = (-1.0, 0.0, 0.0)
    y_minus: Vec3 = (0.0, -1.0, 0.0)
    z_plus: Vec3 = (0.0, 0.0, 1.0)
    origin: Vec3 = (0.0, 0.0, 0.0)
    # (parent link, child link, joint origin in the parent, axis, body) per joint
    chain: list[tuple[str, str, Vec3, Vec3, _Body]] = []
    top = "base"
    if n_joints == 8:
        # The base is the sterno-clavicular joint (fixed to the trunk or the frame).
        cl = seg.girdle_m
        girdle = _combine([_exo("girdle_beam", cl, 0.0), _exo("flexion_drive", cl, 0.0)])
        chain += [
            ("base", "sc_link", origin, z_plus, _combine([_exo("sc_drive", 0.0, 0.0)])),
            ("sc_link", "girdle_link", origin, x_minus, girdle),
        ]
        top = "girdle_link"
    gh: Vec3 = (0.0, -seg.girdle_m, 0.0) if n_joints == 8 else origin
    chain.append((top, "shoulder_link", gh, y_minus, shoulder))
    if n_joints == 8:
        ring = _combine([_exo("rotation_ring", ua, 0.0)])
        chain += [
            ("shoulder_link", "rotation_link", origin, x_minus, ring),
            ("rotation_link", "upper_arm_link", origin, z_plus, upper),
        ]
    else:
        chain.append(("shoulder_link", "upper_arm_link", origin, x_minus, upper))
    if n_joints == 3:
        # Forearm with the wrist unit (at the wrist) and the hand lumped rigidly.
        lumped = _combine(
            [
                *forearm_parts,
                _exo("wrist", 0.0, -fa),
                _human("hand", m, hd, -fa),
                _exo("hand", hd, -fa),
            ]
        )
        chain.append(("upper_arm_link", "forearm_link", (0.0, 0.0, -ua), y_minus, lumped))
    else:
        chain += [
            ("upper_arm_link", "forearm_link", (0.0, 0.0, -ua), y_minus, _combine(forearm_parts)),
            ("forearm_link", "wrist_link", (0.0, 0.0, -fa), z_plus, wrist),
            ("wrist_link", "hand_link", origin, y_minus, hand),
        ]
    return tuple(
        _link(name, parent, child, xyz, axis, body, lim(name), d)
        for name, (parent, child, xyz, axis, body), d in zip(names, chain, damping, strict=True)
    )


def _f(x: float) -> str:
    return f"{x:.9g}"


def _v(v: Sequence[float]) -> str:
    return " ".join(_f(x) for x in v)


def urdf_text(links: Sequence[LinkParams], name: str, *, comment: str = "") -> str:
    """The URDF of a serial chain ``links`` (a fixed base link ``base`` first)."""
    out = ['<?xml version="1.0"?>']
    if comment:
        out.append(f"<!-- {comment} -->")
    out.append(f'<robot name="{name}">')
    out += [
        '  <link name="base">',
        "    <inertial>",
        '      <origin xyz="0 0 0" rpy="0 0 0"/>',
        '      <mass value="0"/>',
        '      <inertia ixx="0" ixy="0" ixz="0" iyy="0" iyz="0" izz="0"/>',
        "    </inertial>",
        "  </link>",
    ]
    for ln in links:
        i = ln.inertia
        out += [
            f'  <link name="{ln.child}">',
            "    <inertial>",
            f'      <origin xyz="{_v(ln.com_m)}" rpy="0 0 0"/>',
            f'      <mass value="{_f(ln.mass_kg)}"/>',
            f'      <inertia ixx="{_f(i[0])}" ixy="{_f(i[1])}" ixz="{_f(i[2])}" '
            f'iyy="{_f(i[3])}" iyz="{_f(i[4])}" izz="{_f(i[5])}"/>',
            "    </inertial>",
            "  </link>",
        ]
        kind = "continuous" if ln.limits_rad is None else "revolute"
        out += [
            f'  <joint name="{ln.joint}" type="{kind}">',
            f'    <parent link="{ln.parent}"/>',
            f'    <child link="{ln.child}"/>',
            f'    <origin xyz="{_v(ln.origin_xyz)}" rpy="{_v(ln.origin_rpy)}"/>',
            f'    <axis xyz="{_v(ln.axis)}"/>',
        ]
        if ln.limits_rad is not None:
            lo, hi = ln.limits_rad
            out.append(f'    <limit lower="{_f(lo)}" upper="{_f(hi)}" effort="30" velocity="20"/>')
        out += [f'    <dynamics damping="{_f(ln.damping_nm_s)}" friction="0"/>', "  </joint>"]
    out.append("</robot>")
    return "\n".join(out) + "\n"


def generate_urdf(
    n_joints: int = 5,
    *,
    body_mass_kg: float = DEFAULT_BODY_MASS_KG,
    body_height_m: float = DEFAULT_BODY_HEIGHT_M,
    variant: str = "paper",
    joint_damping_nm_s: float | Sequence[float] = DEFAULT_DAMPING_NM_S,
) -> str:
    """URDF text of :func:`arm_model` with the same parameters."""
    links = arm_model(
        n_joints,
        body_mass_kg=body_mass_kg,
        body_height_m=body_height_m,
        variant=variant,
        joint_damping_nm_s=joint_damping_nm_s,
    )
    comment = (
        f"exo-hil {n_joints}-DOF upper-limb exoskeleton on a human arm ({variant} variant), "
        f"body mass {_f(body_mass_kg)} kg, height {_f(body_height_m)} m. Human segments: "
        "Winter, Biomechanics and Motor Control of Human Movement, 4th ed., 2009, Table 4.1. "
        "Generated by firmware_sim.models.anthropometry; see README.md."
    )
    return urdf_text(links, f"exo{n_joints}_{variant}", comment=comment)


def shipped_urdf_name(n_joints: int, variant: str) -> str:
    """File name of a shipped default-size model (``exo5_paper.urdf`` …)."""
    return f"exo{n_joints}_{variant}.urdf"


def shipped_urdf_path(n_joints: int = 5, variant: str = "paper") -> Path:
    """Path of the shipped default-size URDF (75 kg, 1.75 m, damping 0.05 N·m·s/rad)."""
    if n_joints not in JOINT_COUNTS or variant not in VARIANTS:
        raise ValueError(f"no shipped model for n_joints={n_joints}, variant={variant!r}")
    res = importlib.resources.files("firmware_sim.models") / shipped_urdf_name(n_joints, variant)
    return Path(str(res))


def write_shipped_models(folder: Path | None = None) -> list[Path]:
    """(Re)write the shipped default-size URDFs; returns their paths."""
    folder = Path(__file__).parent if folder is None else folder
    paths = []
    for n in JOINT_COUNTS:
        for variant in VARIANTS:
            p = folder / shipped_urdf_name(n, variant)
            p.write_text(generate_urdf(n, variant=variant), encoding="utf-8")
            paths.append(p)
    return paths


# -- analytic kinematics (independent of pybullet; for tests and the report) ----------


def _rot(axis: Vec3, angle: float) -> npt.NDArray[np.float64]:
    a = np.asarray(axis, dtype=float)
    a = a / np.linalg.norm(a)
    k = np.array([[0.0, -a[2], a[1]], [a[2], 0.0, -a[0]], [-a[1], a[0], 0.0]])
    out: npt.NDArray[np.float64] = (
        np.eye(3) + math.sin(angle) * k + (1.0 - math.cos(angle)) * (k @ k)
    )
    return out


def gravity_torque(
    links: Sequence[LinkParams], q: Sequence[float], g_m_s2: float = 9.81
) -> npt.NDArray[np.float64]:
    """Joint torques [N·m] that hold the chain static at ``q`` against gravity (-z).

    G_i = Σ_{j ≥ i} m_j g · (a_i × (c_j − p_i)) with a_i, p_i the world axis and
    origin of joint i and c_j the COM of link j (zero rpy origins assumed); the sum
    over j is taken as the outboard mass M_i = Σ_{j ≥ i} m_j and first moment
    S_i = Σ_{j ≥ i} m_j c_j, so Σ_j (c_j − p_i) × m_j w = (S_i − M_i p_i) × w.
    """
    n = len(links)
    rot = np.eye(3)
    pos = np.zeros(3)
    axes, origins, coms = [], [], []
    for ln, qi in zip(links, q, strict=True):
        pos = pos + rot @ np.asarray(ln.origin_xyz)
        rot = rot @ _rot(ln.axis, qi)
        axes.append(rot @ np.asarray(ln.axis) / np.linalg.norm(ln.axis))
        origins.append(pos.copy())
        coms.append(pos + rot @ np.asarray(ln.com_m))
    weight = np.array([0.0, 0.0, -g_m_s2])
    mass = np.array([ln.mass_kg for ln in links])
    outboard_mass = np.cumsum(mass[::-1])[::-1]
    outboard_moment = np.cumsum((mass[:, None] * np.array(coms))[::-1], axis=0)[::-1]
    lever = outboard_moment - outboard_mass[:, None] * np.array(origins)
    tau: npt.NDArray[np.float64] = -np.einsum("ij,ij->i", np.array(axes), np.cross(lever, weight))
    assert tau.shape == (n,)
    return tau


def main() -> None:  # pragma: no cover - maintenance entry point
    """Regenerate the shipped URDFs: ``python -m firmware_sim.models.anthropometry``."""
    for p in write_shipped_models():
        print(p)


if __name__ == "__main__":  # pragma: no cover
    main()
