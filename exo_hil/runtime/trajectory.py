"""Reference trajectories: desired joint positions, velocities and accelerations.

The paper's therapy profile (spec §6) prescribes joint *velocities*::

    y_d,i(t) = c_i (1 − cos(2π t / P_i))
    q_d,i(t) = q_i(0) + c_i t − c_i P_i / (2π) · sin(2π t / P_i)

These velocities are never negative, so the positions grow without bound (joint 5
travels c_5 · 20 s ≈ 15.7 rad in a 20 s run): the paper's plant had unbounded joints.
``reciprocating`` keeps the same speeds and periods but moves back and forth within a
range of motion::

    q_d,i(t) = q_i(0) + c_i P_i / (2π) · (1 − cos(2π t / P_i)),   y_d,i(t) = c_i sin(2π t / P_i)

A smooth move between two poses (quintic, zero velocity and acceleration at both
ends) brings the arm to the start pose before a run.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class Reference:
    """Desired state at one instant; arrays of shape (n,)."""

    q_rad: FloatArray
    dq_rad_s: FloatArray
    ddq_rad_s2: FloatArray


class Trajectory(Protocol):
    """A reference defined for t >= 0."""

    @property
    def duration_s(self) -> float: ...

    def at(self, t_s: float) -> Reference: ...

    def sample(self, t_s: FloatArray) -> Reference:
        """The reference at every time of ``t_s`` at once: arrays of shape (len(t_s), n)."""
        ...


@dataclass(frozen=True)
class CosineVelocityProfile:
    """The paper's (``kind="paper"``) or the reciprocating therapy profile."""

    q0_rad: FloatArray
    amplitude_rad_s: FloatArray
    period_s: FloatArray
    duration_s: float
    reciprocating: bool = False

    def at(self, t_s: float) -> Reference:
        """Reference at time ``t_s`` (seconds from the start of the run)."""
        c, p = self.amplitude_rad_s, self.period_s
        w = 2.0 * math.pi / p
        phase = w * t_s
        sin, cos = np.sin(phase), np.cos(phase)
        if self.reciprocating:
            q = self.q0_rad + c / w * (1.0 - cos)
            dq = c * sin
            ddq = c * w * cos
        else:
            q = self.q0_rad + c * t_s - c / w * sin
            dq = c * (1.0 - cos)
            ddq = c * w * sin
        return Reference(q, dq, ddq)

    def sample(self, t_s: FloatArray) -> Reference:
        """The reference at every time of ``t_s``: arrays of shape (len(t_s), n)."""
        return self.at(np.asarray(t_s, dtype=float)[:, None])  # type: ignore[arg-type]


@dataclass(frozen=True)
class QuinticMove:
    """Point-to-point move with zero velocity and acceleration at both ends."""

    q_start_rad: FloatArray
    q_end_rad: FloatArray
    duration_s: float

    def at(self, t_s: float) -> Reference:
        """Reference at time ``t_s`` from the start of the move (held after the end)."""
        d = self.q_end_rad - self.q_start_rad
        if self.duration_s <= 0.0:
            zero = np.zeros_like(d)
            return Reference(self.q_end_rad.copy(), zero, zero.copy())
        tau = min(max(t_s / self.duration_s, 0.0), 1.0)
        return self._at_phase(tau)

    def _at_phase(self, tau: Any) -> Reference:
        d = self.q_end_rad - self.q_start_rad
        s = 10 * tau**3 - 15 * tau**4 + 6 * tau**5
        ds = (30 * tau**2 - 60 * tau**3 + 30 * tau**4) / self.duration_s
        dds = (60 * tau - 180 * tau**2 + 120 * tau**3) / self.duration_s**2
        return Reference(self.q_start_rad + s * d, ds * d, dds * d)

    def sample(self, t_s: FloatArray) -> Reference:
        """The reference at every time of ``t_s``: arrays of shape (len(t_s), n)."""
        t = np.asarray(t_s, dtype=float)[:, None]
        if self.duration_s <= 0.0:
            shape = (t.shape[0], self.q_end_rad.shape[0])
            zero = np.zeros(shape)
            return Reference(np.broadcast_to(self.q_end_rad, shape).copy(), zero, zero.copy())
        return self._at_phase(np.clip(t / self.duration_s, 0.0, 1.0))


class ReferenceRows:
    """A trajectory's reference at the cycles k = 0, 1, … of a run, sampled ahead.

    The first ``first`` cycles are sampled at once (in one vectorised call, before
    the run starts), later ones in blocks of ``block`` cycles, so a long run neither
    holds its whole reference in memory nor spends a realtime cycle sampling it.
    Rows are read-only views: the controller and the log share them.
    """

    def __init__(
        self,
        traj: Trajectory,
        period_s: float,
        cycles: int,
        *,
        first: int = 65536,
        block: int = 128,
    ) -> None:
        self._traj = traj
        self._period = period_s
        self._block = block
        self._fill(0, min(cycles, first) + 1)

    def _fill(self, k0: int, count: int) -> None:
        refs = self._traj.sample((np.arange(count, dtype=np.float64) + k0) * self._period)
        for rows in (refs.q_rad, refs.dq_rad_s, refs.ddq_rad_s2):
            rows.setflags(write=False)
        self._k0 = k0
        self._rows = refs
        self._end = k0 + count  # rows k0 .. end-1 are held

    def at(self, k: int) -> tuple[Reference, FloatArray]:
        """The reference at cycle ``k`` and y_d(k+1) (cycles come in increasing order)."""
        if k + 1 >= self._end or k < self._k0:
            self._fill(k, self._block + 1)
        i = k - self._k0
        r = self._rows
        return Reference(r.q_rad[i], r.dq_rad_s[i], r.ddq_rad_s2[i]), r.dq_rad_s[i + 1]


def therapy_trajectory(
    kind: str,
    q0_rad: FloatArray,
    amplitude_rad_s: FloatArray,
    period_s: FloatArray,
    duration_s: float,
) -> CosineVelocityProfile:
    """The configured therapy trajectory (``kind`` is ``"paper"`` or ``"reciprocating"``)."""
    return CosineVelocityProfile(
        q0_rad=np.asarray(q0_rad, dtype=float),
        amplitude_rad_s=np.asarray(amplitude_rad_s, dtype=float),
        period_s=np.asarray(period_s, dtype=float),
        duration_s=duration_s,
        reciprocating=kind == "reciprocating",
    )
