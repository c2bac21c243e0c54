"""The drive's encoder: quantized position, optional noise and latency, filtered velocity."""

from __future__ import annotations

import math
import random
from collections import deque

_TWO_PI = 2.0 * math.pi
_floor = math.floor


class Encoder:
    """Absolute multi-turn encoder as a drive reads it, one sample per control period.

    Position: ``counts = round(q·cpr/2π + noise)``, ``noise ~ N(0, noise_counts²)``
    (seeded), reported ``counts·2π/cpr`` after ``latency_samples`` samples of delay.
    Velocity: backward difference of the reported positions, ``v_raw(k) = (p(k) −
    p(k−1)) / T``, through a first-order low-pass discretised exactly for a held input,
    ``v(k) = v(k−1) + α (v_raw(k) − v(k−1))``, ``α = 1 − exp(−2π f_c T)``
    (``f_c = 0``: ``α = 1``, the raw difference). The first sample has ``v = 0``.

    A sample ``periods`` control periods after the previous one (a realtime drive
    whose SYNCs stopped for a while: its physics ran on) differences over that time,
    ``v_raw = Δp / (periods·T)``, and filters with ``α = 1 − (1 − α₁)^periods``, the
    same low-pass held for the longer interval; no period elapsed: the velocity holds.
    With latency, the time differenced over is that of the two delayed samples reported,
    which the delay line keeps with them: a joint at constant speed reads its speed
    whatever the gaps between the samples (dividing the delayed Δp by the newest gap
    instead read a speed ×G on the sample after a gap of G periods, and faulted
    OVER_SPEED after a stalled master).
    """

    __slots__ = (
        "_alpha",
        "_buf",
        "_gauss",
        "_noise",
        "_prev",
        "_scale",
        "_to_rad",
        "_v",
        "period_s",
    )

    def __init__(
        self,
        cpr: int,
        period_s: float,
        *,
        filter_hz: float = 0.0,
        noise_counts: float = 0.0,
        latency_samples: int = 0,
        rng: random.Random | None = None,
    ) -> None:
        self.period_s = period_s
        self._scale = cpr / _TWO_PI
        self._to_rad = _TWO_PI / cpr
        self._alpha = 1.0 if filter_hz <= 0 else 1.0 - math.exp(-_TWO_PI * filter_hz * period_s)
        self._noise = noise_counts
        self._gauss = (rng or random.Random(0)).gauss
        # the delay line of (position, periods since the sample before it); None
        # without latency (the sample is reported at once)
        self._buf: deque[tuple[float, int]] | None = (
            deque(maxlen=latency_samples + 1) if latency_samples > 0 else None
        )
        self._prev: float | None = None
        self._v = 0.0

    @property
    def counts_per_rad(self) -> float:
        """``cpr / 2π``."""
        return self._scale

    @property
    def rad_per_count(self) -> float:
        """``2π / cpr``."""
        return self._to_rad

    @property
    def alpha(self) -> float:
        """The velocity low-pass's gain per period (1: the raw difference)."""
        return self._alpha

    @property
    def noiseless(self) -> bool:
        """No noise: no random draw, what :class:`~firmware_sim.bank.DriveBank`'s
        kernel steps itself (its delay line included)."""
        return self._noise <= 0.0

    @property
    def latency_samples(self) -> int:
        """Samples of delay on the reading."""
        buf = self._buf
        return 0 if buf is None or buf.maxlen is None else buf.maxlen - 1

    def sample(self, q_rad: float, periods: int = 1) -> tuple[float, float]:
        """Feed the true position ``periods`` periods after the previous sample; return
        (position_rad, velocity_rad_s)."""
        x = q_rad * self._scale
        if self._noise > 0.0:
            x += self._gauss(0.0, self._noise)
        p = _floor(x + 0.5) * self._to_rad
        buf = self._buf
        if buf is not None:
            buf.append((p, periods))
            p, periods = buf[0]  # the sample reported, and the time since the one before it
        prev = self._prev
        self._prev = p
        if prev is None:
            return p, self._v
        v = self._v
        if periods == 1:
            v = self._v = v + self._alpha * ((p - prev) / self.period_s - v)
            return p, v
        if periods <= 0:
            self._prev = prev  # no time has passed: nothing to difference over
            return p, v
        alpha = 1.0 - (1.0 - self._alpha) ** periods
        v = self._v = v + alpha * ((p - prev) / (periods * self.period_s) - v)
        return p, v
