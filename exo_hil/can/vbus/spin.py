"""How long a wait for frames spins on the ring before it sleeps.

A member that is asleep when a frame comes costs the sender a FIFO write, and on
this project's 2-core VM a wake-up across the cores ≈ 90 µs each way
(``docs/performance.md``). A wait that spins through the other side's turn costs
neither side a wake-up, only the CPU of the spin (which gives way, ``sched_yield``,
to whatever shares its core).

:class:`SpinBudget` is that spin's length: a fixed one (``timing.spin_us``), or, in
lockstep, one adapted to the other side's turns. Lockstep is a strict alternation,
so the time one side waits is the other side's turn; the adaptive budget is the
90th percentile of the last :data:`WINDOW` waits with a margin, so that most turns
end inside the spin. Turns longer than the cap (a machine so loaded that the other
side waits for a core) get the fixed spin: spinning through them would only burn a
core that the other side may need.

Under SCHED_FIFO a spin has a second cost. Linux gives realtime tasks at most
``kernel.sched_rt_runtime_us`` of every ``sched_rt_period_us`` on a core (950 000 of
1 000 000 by default) and then takes the core from them until the period ends: a
loop that spins through most of its spare time is stopped for tens of milliseconds
about once a second, longer than a drive's command watchdog. :class:`DutyGuard`
keeps the realtime loop's time on the processor under that share by shortening its
spins (the realtime clock's and every wait's), and says so when even without them
the loop needs more than the share.
"""

from __future__ import annotations

import math
import threading
import time
from collections import deque
from collections.abc import Callable
from pathlib import Path

#: waits remembered for the percentile (a lockstep cycle has one wait a side)
WINDOW = 16
#: which of the last waits the budget covers (0.9: all but the longest one or two)
QUANTILE = 0.9
#: the budget's margin over that percentile, relative and absolute
MARGIN = 1.25
SLACK_S = 20e-6


class SpinBudget:
    """The spin of each wait: ``base_s`` fixed; with ``max_s`` above it, adaptive.

    Parameters
    ----------
    base_s
        The fixed spin (and the adaptive one's floor) [s].
    max_s
        The adaptive spin's cap [s]; at most ``base_s`` (0 by default): fixed.
    """

    def __init__(self, base_s: float, max_s: float = 0.0) -> None:
        for name, value in (("base_s", base_s), ("max_s", max_s)):
            if not (value >= 0.0 and math.isfinite(value)):
                raise ValueError(f"spin {name} must be a number of seconds >= 0, got {value!r}")
        self.base_s = float(base_s)
        self.max_s = float(max_s)
        self._waits: list[float] = []
        self._at = 0
        self._budget = self.base_s

    @property
    def adaptive(self) -> bool:
        """Whether the spin follows the waits (a cap above the base)."""
        return self.max_s > self.base_s

    def budget(self) -> float:
        """The spin of the next wait [s] (shortened while a :class:`DutyGuard` is on)."""
        return guarded(self._budget if self.adaptive else self.base_s)

    def note(self, waited_s: float) -> None:
        """A wait that ended after ``waited_s`` (spun or slept); the budget is
        recomputed every :data:`WINDOW` waits."""
        if not self.adaptive:
            return
        waits = self._waits
        if len(waits) < WINDOW:
            waits.append(waited_s)
        else:
            waits[self._at] = waited_s
        self._at = (self._at + 1) % WINDOW
        if self._at == 0:
            self._budget = adaptive_budget(waits, self.base_s, self.max_s)


def adaptive_budget(waits: list[float], base_s: float, max_s: float) -> float:
    """The spin that covers the :data:`QUANTILE` of ``waits`` with the margin, between
    ``base_s`` and ``max_s``; ``base_s`` when that quantile itself is beyond ``max_s``
    (or the cap is no higher than ``base_s``: a fixed spin)."""
    if not waits or max_s <= base_s:
        return base_s
    ordered = sorted(waits)
    q = ordered[min(len(ordered) - 1, math.ceil(QUANTILE * len(ordered)) - 1)]
    if q > max_s:
        return base_s
    return min(max_s, max(base_s, q * MARGIN + SLACK_S))


#: the realtime loop's share of the processor is held this far under the kernel's
#: realtime share (0.95 by default: 0.85), a margin for the windows' misalignment
#: with the kernel's period and for the other realtime work on the core
DUTY_MARGIN = 0.10
#: the guard measures the loop's share over windows of this length [s]
DUTY_WINDOW_S = 0.05
#: spin scale change per unit of share over or under the limit, each window
DUTY_GAIN = 2.0

_RT_RUNTIME = Path("/proc/sys/kernel/sched_rt_runtime_us")
_RT_PERIOD = Path("/proc/sys/kernel/sched_rt_period_us")


def rt_share(runtime: Path = _RT_RUNTIME, period: Path = _RT_PERIOD) -> float | None:
    """The share of a core Linux lets realtime tasks have (``sched_rt_runtime_us`` /
    ``sched_rt_period_us``); None when unlimited (-1) or not known."""
    try:
        rt, per = int(runtime.read_text()), int(period.read_text())
    except (OSError, ValueError):
        return None
    if rt < 0 or per <= 0:
        return None
    return min(1.0, rt / per)


class DutyGuard:
    """Holds a realtime loop thread's time on the processor under ``limit`` (a share
    of the wall time) by scaling the spins down: every :data:`DUTY_WINDOW_S` the
    thread's share of that window is measured (``time.thread_time``) and the spin
    scale (0..1) moves by :data:`DUTY_GAIN` times the share's distance to ``limit``
    (more spin when under it, less when over).

    Only the thread that made the guard measures (other threads see the last
    scale). ``warn`` gets one line when the loop is over ``limit`` with no spin left:
    its own work needs more than the share, and the kernel will stop it.
    """

    def __init__(
        self,
        limit: float,
        *,
        kernel_share: float | None = None,
        warn: Callable[[str], None] | None = None,
        clock: Callable[[], float] = time.perf_counter,
        cpu_clock: Callable[[], float] = time.thread_time,
    ) -> None:
        if not 0.0 < limit <= 1.0:
            raise ValueError(f"duty limit must be a share in (0, 1], got {limit!r}")
        self.limit = limit
        self.kernel_share = kernel_share
        self._warn = warn
        self._clock, self._cpu_clock = clock, cpu_clock
        self._thread = threading.get_ident()
        self._scale = 1.0
        self._wall_at = clock()
        self._cpu_at = cpu_clock()
        #: the highest share of a window so far, and the windows over the limit
        self.peak_share = 0.0
        self.windows_over = 0
        self.warned = False
        #: the shares of the last windows, a second's worth (newest last)
        self._recent: deque[float] = deque(maxlen=round(1.0 / DUTY_WINDOW_S))

    def scale(self) -> float:
        """The spins' scale now (0..1); measures first when a window has passed."""
        if threading.get_ident() == self._thread:
            now = self._clock()
            if now - self._wall_at >= DUTY_WINDOW_S:
                self._measure(now)
        return self._scale

    def recent_peak(self) -> float:
        """The highest share of the windows of about the last second (0: none yet)."""
        return max(self._recent, default=0.0)

    def _measure(self, now: float) -> None:
        cpu = self._cpu_clock()
        share = (cpu - self._cpu_at) / (now - self._wall_at)
        self._wall_at, self._cpu_at = now, cpu
        self.peak_share = max(self.peak_share, share)
        self._recent.append(share)
        if share > self.limit:
            self.windows_over += 1
            if self._scale == 0.0 and not self.warned and self._warn is not None:
                self.warned = True
                kernel = (
                    f"; the kernel stops realtime tasks above {self.kernel_share:.0%} of "
                    "a core (kernel.sched_rt_runtime_us), for tens of ms: expect stalls"
                    if self.kernel_share is not None
                    else ""
                )
                self._warn(
                    f"realtime loop on the processor {share:.0%} of the time with no spin "
                    f"left (limit {self.limit:.0%}){kernel}"
                )
        self._scale = min(1.0, max(0.0, self._scale + DUTY_GAIN * (self.limit - share)))


_guard: DutyGuard | None = None


def duty_guard() -> DutyGuard | None:
    """The guard on now (:func:`guard_duty`), if any."""
    return _guard


def guarded(spin_s: float) -> float:
    """``spin_s`` as the guard on now scales it (unchanged without one)."""
    guard = _guard
    return spin_s if guard is None else spin_s * guard.scale()


def guard_duty(guard: DutyGuard | None) -> DutyGuard | None:
    """Put ``guard`` on for this process's spins (None: off); returns the previous one."""
    global _guard
    previous, _guard = _guard, guard
    return previous
