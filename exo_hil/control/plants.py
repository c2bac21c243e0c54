"""Miniature plants for exercising a controller without the virtual exoskeleton.

:class:`DelayedDrives` is the default session's plant reduced to what a controller
sees: independent inertias behind CANopen-style drives. A command acts from the next
SYNC on, the drive reports it in 1 mN·m, and the velocity is a differenced 17-bit
encoder through a 250 Hz first-order filter. The benchmarks (``tools/bench_control.py``)
and the hot-path tests use it to run a controller in closed loop in microseconds.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]

#: counts per turn of the drives' encoders
ENCODER_CPR = 131072


class DelayedDrives:
    """Inertias with gains ``b`` (ψ2 = T/J, per joint) behind delayed, quantizing drives.

    Parameters
    ----------
    b
        Velocity gained per N·m and period, per joint (the exoskeleton's run from about
        0.003 at the shoulder to 0.017 at the wrist).
    period_s
        The control period T.
    damping
        Viscous loss per period, as a fraction of the velocity.
    """

    def __init__(self, b: Sequence[float], period_s: float = 0.001, damping: float = 0.05):
        self.b = np.asarray(b, dtype=float)
        n = self.b.shape[0]
        self.period_s = period_s
        self.damping = damping
        self.q = np.zeros(n)
        self.v = np.zeros(n)
        self.latched = np.zeros(n)
        self.p_prev = np.zeros(n)
        self.v_meas = np.zeros(n)
        self.alpha = 1.0 - math.exp(-2.0 * math.pi * 250.0 * period_s)

    def measure(self) -> FloatArray:
        """The filtered encoder velocity of every joint [rad/s]."""
        quantum = 2.0 * math.pi / ENCODER_CPR
        p = np.floor(self.q / quantum + 0.5) * quantum
        self.v_meas = self.v_meas + self.alpha * ((p - self.p_prev) / self.period_s - self.v_meas)
        self.p_prev = p
        return self.v_meas.copy()

    def command(self, u: FloatArray) -> None:
        """Apply the torque latched at the last SYNC and latch ``u`` (in 1 mN·m steps)."""
        applied, self.latched = self.latched, np.round(u * 1000.0) / 1000.0
        self.v = self.v + self.b * (applied - self.damping * self.v)
        self.q = self.q + self.period_s * self.v
