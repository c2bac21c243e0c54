"""The realtime loop's share of the processor held under the kernel's realtime share.

Linux stops SCHED_FIFO tasks that use more than ``sched_rt_runtime_us`` of every
``sched_rt_period_us`` on a core (95 % by default) until the period ends: a spinning
realtime master was measured at 93-97 % per second and stalled 18-24 ms, one second
apart, past its drives' 20 ms watchdog (docs/performance.md). The guard shortens the
spins until the loop is under its limit, and says so when its own work is over it.
"""

from __future__ import annotations

import threading
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from exo_hil.can.vbus import spin as spinmod
from exo_hil.can.vbus.spin import DUTY_WINDOW_S, DutyGuard, SpinBudget, guard_duty, rt_share
from exo_hil.runtime import clock as clockmod
from exo_hil.runtime.clock import RealtimeClock


class Loop:
    """A 1 kHz loop on fake clocks: each cycle is ``work`` of processor time plus the
    guarded spin (``spin`` at scale 1), the rest of the period asleep."""

    def __init__(self, work: float, spin: float, period: float = 1e-3) -> None:
        self.work, self.spin, self.period = work, spin, period
        self.wall = self.cpu = 0.0
        self.said: list[str] = []
        self.guard = DutyGuard(0.85, kernel_share=0.95, warn=self.said.append,
                               clock=lambda: self.wall, cpu_clock=lambda: self.cpu)  # fmt: skip

    def run(self, seconds: float) -> list[float]:
        """Run; the share of each window of the guard's length."""
        shares, wall0, cpu0 = [], self.wall, self.cpu
        for _ in range(round(seconds / self.period)):
            on = self.work + self.spin * self.guard.scale()
            self.cpu += min(on, self.period)
            self.wall += self.period
            if self.wall - wall0 >= DUTY_WINDOW_S - 1e-12:
                shares.append((self.cpu - cpu0) / (self.wall - wall0))
                wall0, cpu0 = self.wall, self.cpu
        return shares


@settings(max_examples=60, deadline=None)
@given(work=st.floats(0.05e-3, 0.8e-3), spin=st.floats(0.0, 0.6e-3))
def test_the_loop_settles_under_its_limit_when_its_work_fits(work: float, spin: float) -> None:
    loop = Loop(work, spin)
    shares = loop.run(2.0)
    settled = shares[10:]  # half a second
    assert max(settled) <= 0.85 + 0.02
    if work + spin <= 0.85e-3:  # never over: the spin is left whole
        assert loop.guard.scale() == 1.0 and loop.guard.windows_over == 0
    else:  # as much spin as fits, not none
        assert loop.guard.scale() == pytest.approx((0.85e-3 - work) / spin, abs=0.05)
    assert loop.said == []


def test_the_measured_realtime_master_would_have_stayed_under_the_kernels_share() -> None:
    """The default realtime mfacc session of 2026-12-21: 0.62 ms of work and spins of
    0.30 ms (the clock's) a cycle, on the processor 93-97 % of each second."""
    loop = Loop(0.62e-3, 0.30e-3)
    before = (0.62e-3 + 0.30e-3) / 1e-3
    assert before > 0.9
    shares = loop.run(3.0)
    assert max(shares[5:]) <= 0.87
    # over the kernel's own period (1 s), with the first windows' spin included
    assert sum(shares[:20]) / 20 < 0.95


def test_work_over_the_limit_leaves_no_spin_and_says_so_once() -> None:
    loop = Loop(0.9e-3, 0.3e-3)
    loop.run(1.0)
    assert loop.guard.scale() == 0.0
    assert len(loop.said) == 1 and "\n" not in loop.said[0]
    assert loop.said[0].startswith("realtime loop on the processor 90% of the time")
    assert "no spin left (limit 85%)" in loop.said[0]
    assert "above 95% of a core (kernel.sched_rt_runtime_us)" in loop.said[0]


def test_the_recent_peak_is_the_busiest_window_of_about_the_last_second() -> None:
    loop = Loop(0.3e-3, 0.0)
    assert loop.guard.recent_peak() == 0.0
    loop.run(0.5)
    loop.work = 0.9e-3  # a busy tenth of a second ...
    loop.run(0.1)
    loop.work = 0.3e-3
    loop.run(0.5)
    assert loop.guard.recent_peak() == pytest.approx(0.9)
    loop.run(1.0)  # ... a second ago
    assert loop.guard.recent_peak() == pytest.approx(0.3)
    assert loop.guard.peak_share == pytest.approx(0.9)


def test_only_the_guarded_thread_measures() -> None:
    loop = Loop(0.95e-3, 0.0)
    loop.wall, loop.cpu = 1.0, 1.0  # a window's worth of full share
    seen: list[float] = []
    t = threading.Thread(target=lambda: seen.append(loop.guard.scale()))
    t.start()
    t.join()
    assert seen == [1.0] and loop.guard.windows_over == 0
    assert loop.guard.scale() < 1.0 and loop.guard.windows_over == 1


@pytest.mark.parametrize(
    ("runtime", "period", "want"),
    [("950000\n", "1000000\n", 0.95), ("-1\n", "1000000\n", None), ("x", "1000000", None),
     ("1000000", "1000000", 1.0), (None, "1000000", None)],
)  # fmt: skip
def test_the_kernels_realtime_share_is_read_from_proc(
    tmp_path: Path, runtime: str | None, period: str, want: float | None
) -> None:
    rt, per = tmp_path / "rt", tmp_path / "per"
    if runtime is not None:
        rt.write_text(runtime)
    per.write_text(period)
    assert rt_share(rt, per) == want


@pytest.fixture
def guard_on() -> object:
    guard = DutyGuard(0.85)
    previous = guard_duty(guard)
    yield guard
    guard_duty(previous)


def test_every_waits_spin_is_scaled_by_the_guard(guard_on: DutyGuard) -> None:
    budget = SpinBudget(300e-6)
    guard_on._scale = 0.25
    assert budget.budget() == pytest.approx(75e-6)
    guard_duty(None)
    assert budget.budget() == pytest.approx(300e-6)


def test_the_realtime_clock_sleeps_to_the_deadline_with_no_spin_left(
    guard_on: DutyGuard, monkeypatch: pytest.MonkeyPatch
) -> None:
    slept: list[float] = []
    real_sleep = clockmod.time.sleep
    monkeypatch.setattr(clockmod.time, "sleep", lambda s: (slept.append(s), real_sleep(s)))
    clock = RealtimeClock(5e-3)
    clock.start()
    guard_on._scale = 0.0
    clock.wait_cycle(1)
    guard_on._scale = 1.0
    clock.wait_cycle(2)
    assert len(slept) == 2
    # the whole way (less what the call itself took) against all but the spin
    assert 4.0e-3 < slept[0] <= 5e-3 and slept[1] <= 5e-3 - clock.spin_s + 1e-4


def test_the_guard_is_off_by_default() -> None:
    assert spinmod.duty_guard() is None
