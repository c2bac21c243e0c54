"""A small URDF loader for serial chains of revolute joints (xml.etree).

Revolute and continuous joints become :class:`~exo_hil.control.rigid_body.Joint`;
fixed joints are folded in: a fixed joint before the first moving joint moves the
first joint's origin, a fixed joint after a moving link merges the child link's
inertia into that link. Branching chains and prismatic/floating joints are refused.
Loading reads the file; nothing in the control step does.
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np

from exo_hil.control._checks import FloatArray
from exo_hil.control.rigid_body import (
    GRAVITY,
    Joint,
    RobotModel,
    params_from_com,
    params_from_spatial,
    rpy_matrix,
    skew,
    spatial_inertia,
)
from exo_hil.errors import ControlError


def _vec(text: str | None, default: tuple[float, float, float]) -> FloatArray:
    if text is None:
        return np.array(default, dtype=np.float64)
    parts = text.split()
    if len(parts) != 3:
        raise ControlError(f"expected 3 numbers in URDF attribute, got {text!r}")
    return np.array([float(p) for p in parts])


def _origin(el: ET.Element | None) -> tuple[FloatArray, FloatArray]:
    if el is None:
        return np.eye(3), np.zeros(3)
    return rpy_matrix(_vec(el.get("rpy"), (0, 0, 0))), _vec(el.get("xyz"), (0, 0, 0))


def _link_params(link: ET.Element | None) -> FloatArray:
    if link is None:
        return np.zeros(10)
    inertial = link.find("inertial")
    if inertial is None:
        return np.zeros(10)
    mass_el = inertial.find("mass")
    mass = float(mass_el.get("value", "0")) if mass_el is not None else 0.0
    rot, com = _origin(inertial.find("origin"))
    i_el = inertial.find("inertia")
    names = ("ixx", "ixy", "ixz", "iyy", "iyz", "izz")
    vals = [float(i_el.get(k, "0")) if i_el is not None else 0.0 for k in names]
    ixx, ixy, ixz, iyy, iyz, izz = vals
    i_com = np.array([[ixx, ixy, ixz], [ixy, iyy, iyz], [ixz, iyz, izz]])
    return params_from_com(mass, com, rot @ i_com @ rot.T)


def _move_params(pi: FloatArray, rot: FloatArray, xyz: FloatArray) -> FloatArray:
    """Express a child's π (given in its own frame) in the parent's frame."""
    e = rot.T
    x = np.zeros((6, 6))
    x[:3, :3] = e
    x[3:, 3:] = e
    x[3:, :3] = -e @ skew(xyz)
    return params_from_spatial(x.T @ spatial_inertia(pi) @ x)


def parse_urdf(text: str, gravity: tuple[float, float, float] = GRAVITY) -> RobotModel:
    """Build a :class:`RobotModel` from URDF text (a serial revolute chain)."""
    try:
        root = ET.fromstring(text)
    except ET.ParseError as err:
        raise ControlError(f"expected well-formed URDF XML, got a parse error: {err}") from err
    links = {el.get("name", ""): el for el in root.findall("link")}
    by_parent: dict[str, list[ET.Element]] = {}
    children = set()
    for j in root.findall("joint"):
        parent_el = j.find("parent")
        child_tag = j.find("child")
        if parent_el is None or child_tag is None:
            raise ControlError(f"expected parent and child in URDF joint {j.get('name')!r}")
        by_parent.setdefault(parent_el.get("link", ""), []).append(j)
        children.add(child_tag.get("link", ""))
    roots = [name for name in links if name not in children]
    if len(roots) != 1:
        raise ControlError(f"expected one root link in the URDF, got {roots}")
    joints: list[Joint] = []
    current: str
    params: list[FloatArray] = []
    pending_rot, pending_xyz = np.eye(3), np.zeros(3)  # fixed transform since last link
    current = roots[0]
    while current in by_parent:
        nxt = by_parent[current]
        if len(nxt) != 1:
            raise ControlError(f"expected a serial chain, link {current!r} has {len(nxt)} children")
        j = nxt[0]
        kind = j.get("type", "")
        rot, xyz = _origin(j.find("origin"))
        # compose: pending (from the last moving link frame) then this origin
        rot_total = pending_rot @ rot
        xyz_total = pending_xyz + pending_rot @ xyz
        child_el = j.find("child")
        assert child_el is not None
        child: str = child_el.get("link", "")
        if kind in ("revolute", "continuous"):
            axis_el = j.find("axis")
            axis = _vec(axis_el.get("xyz") if axis_el is not None else None, (1, 0, 0))
            norm = float(np.linalg.norm(axis))
            if norm == 0.0:
                raise ControlError(f"expected a nonzero axis in URDF joint {j.get('name')!r}")
            joints.append(Joint(j.get("name", ""), rot_total, xyz_total, axis / norm))
            params.append(_link_params(links.get(child)))
            pending_rot, pending_xyz = np.eye(3), np.zeros(3)
        elif kind == "fixed":
            if params:
                params[-1] = params[-1] + _move_params(
                    _link_params(links.get(child)), rot_total, xyz_total
                )
            pending_rot, pending_xyz = rot_total, xyz_total
        else:
            raise ControlError(
                f"expected revolute, continuous or fixed joints, got {kind!r} in "
                f"joint {j.get('name')!r}"
            )
        current = child
    if not joints:
        raise ControlError("expected at least one revolute joint in the URDF, got none")
    return RobotModel(tuple(joints), np.array(params), np.array(gravity, dtype=np.float64))


def load_urdf(path: str | Path, gravity: tuple[float, float, float] = GRAVITY) -> RobotModel:
    """Read a URDF file and build its :class:`RobotModel` (see :func:`parse_urdf`)."""
    try:
        text = Path(path).read_text(encoding="utf-8")
    except OSError as err:
        raise ControlError(f"expected a readable URDF file at {str(path)!r}: {err}") from err
    return parse_urdf(text, gravity)
