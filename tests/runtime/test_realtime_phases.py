"""A realtime session keeps its period across its phases (start-up, move, run)."""

from __future__ import annotations

import dataclasses
import re
import time
from pathlib import Path

import numpy as np
import pytest

from exo_hil.config import load_config
from exo_hil.runtime.clock import LockstepClock, RealtimeClock
from exo_hil.runtime.runner import RunOptions, run_session

from .hoststall import run_with_attempts

#: periods a host hiccup may cost a 2-cycle wait; a phase restarted at the wrong cycle
#: costs (or skips) the whole earlier phase: 50 periods here
HICCUP_PERIODS = 10


def test_a_clock_started_at_a_later_cycle_does_not_wait_for_the_earlier_ones() -> None:
    clock = RealtimeClock(0.001)
    clock.start()
    for k in range(50):
        clock.wait_cycle(k)
    clock.start(50)  # the next phase begins: cycle 50 is due now, 51 one period later
    skipped = clock.skipped
    t0 = time.perf_counter()
    clock.wait_cycle(50)
    clock.wait_cycle(51)
    elapsed = time.perf_counter() - t0
    assert 0.0008 < elapsed < 0.02  # one period, not the 50 of the earlier phase
    # nor are the earlier phase's 50 periods counted as lost to an overrun
    assert clock.skipped - skipped < HICCUP_PERIODS, clock.skipped - skipped


class _RecordingClock(LockstepClock):
    """A lockstep clock that records the cycle each phase starts at."""

    starts: list[int]

    def start(self, first_cycle: int = 0) -> None:
        self.starts.append(first_cycle)


def test_the_run_phase_starts_the_clock_at_the_cycle_after_the_move(
    vbus_dir: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    # the deterministic half of the test below: restarting the clock at cycle 0 for the
    # run (the old bug) stalled a realtime master by the start-up's and the move's periods
    clocks: list[_RecordingClock] = []

    def make_clock(kind: str, period_s: float) -> _RecordingClock:
        clock = _RecordingClock(period_s)
        clock.starts = []
        clocks.append(clock)
        return clock

    monkeypatch.setattr("exo_hil.runtime.runner.make_clock", make_clock)
    cfg = load_config(
        None,
        overrides={
            "bus.channel": "vcan-rtmove-ls",
            "timing.duration_s": 0.2,
            "robot.start_pose_rad": [0.05] * 5,
            "session.start_move_s": 0.3,
        },
        environ={},
    )
    result = run_session(cfg, RunOptions(log_path=None, sim="inprocess"))
    assert result.exit_code == 0, result.reason
    (clock,) = clocks
    move_cycles = round(0.3 / 0.001) + 1
    # the session, then its first cycle after the wait for the drives
    assert clock.starts[:2] == [0, 0], clock.starts
    assert len(clock.starts) == 3
    # start-up cycles (ready, enable) + the move's, then the run goes on from there
    assert clock.starts[2] >= move_cycles, clock.starts
    assert clock.starts[2] <= result.cycles - result.run_cycles, clock.starts


class _SkipRecordingClock(RealtimeClock):
    """A realtime clock that records the periods lost after each cycle's wait."""

    after: list[tuple[int, int]]

    def wait_cycle(self, k: int) -> float:
        late = super().wait_cycle(k)
        self.after.append((k, self.skipped))
        return late


def test_the_wait_for_the_drives_is_not_an_overrun(
    vbus_dir: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The drives take 100 ms to answer: the first cycle on the clock starts after
    that, with no period lost (the wait once counted as an overrun of 100 periods in
    every realtime session: its figures, the log's time and a stop's explanation)."""
    from exo_hil.profiles.exo_master import DriveMaster

    clocks: list[_SkipRecordingClock] = []

    def make_clock(kind: str, period_s: float) -> _SkipRecordingClock:
        assert kind == "realtime"
        clock = _SkipRecordingClock(period_s)
        clock.after = []
        clocks.append(clock)
        return clock

    wait = DriveMaster.wait_for_drives

    def slow_drives(self: DriveMaster, timeout_s: float, sync_period_s: float) -> None:
        wait(self, timeout_s, sync_period_s)
        time.sleep(0.100)

    monkeypatch.setattr("exo_hil.runtime.runner.make_clock", make_clock)
    monkeypatch.setattr(DriveMaster, "wait_for_drives", slow_drives)
    cfg = load_config(
        None,
        overrides={
            "bus.channel": "vcan-rt-bringup",
            "timing.clock": "realtime",
            "timing.duration_s": 0.05,
            "session.ramp_down_s": 0.05,
        },
        environ={},
    )
    result = run_with_attempts(lambda: run_session(cfg, RunOptions(log_path=None, sim="inprocess")))
    assert result.exit_code == 0, result.reason
    clock = clocks[-1]
    _, first_skipped = clock.after[0]
    assert first_skipped < HICCUP_PERIODS, clock.after[:3]


def test_realtime_session_with_a_start_move_meets_no_watchdog(vbus_dir: Path) -> None:
    # the move to a start pose away from the rest pose takes its own cycles; restarting
    # the clock at cycle 0 for the run stalled the master by as many periods (≈ 0.3 s)
    # at the run's first cycle, and every drive's 20 ms command watchdog tripped. The
    # drives are enabled no longer than that takes to show (a 0.2 s run, a 0.1 s ramp
    # down, which the rate limit lengthens if it must): every enabled second on this
    # shared host is a chance of a 20 ms stall that is not ours (a 0.5 s run and the
    # default 0.6 s ramp down had twice the exposure)
    cfg = load_config(
        None,
        overrides={
            "bus.channel": "vcan-rtmove",
            "timing.clock": "realtime",
            "timing.duration_s": 0.2,
            "robot.start_pose_rad": [0.05] * 5,
            "session.start_move_s": 0.3,
            "session.ramp_down_s": 0.1,
        },
        environ={},
    )
    result = run_with_attempts(lambda: run_session(cfg, RunOptions(log_path=None, sim="process")))
    assert result.exit_code == 0, result.reason
    assert result.run_cycles == 200


def test_the_periods_a_stall_loses_show_in_the_log_time() -> None:
    clock = RealtimeClock(0.001)
    clock.start()
    clock.wait_cycle(0)
    # from cycle 0's slot: a host stall between the start and cycle 0 is an overrun of
    # its own (seen in a full run on a loaded machine), not the one this test makes
    overruns, skipped = clock.stats.overruns, clock.skipped
    t0 = time.perf_counter()
    time.sleep(0.0105)  # the master stalls ~10 periods
    clock.wait_cycle(1)
    stalled = (time.perf_counter() - t0) / clock.period_s  # periods, to cycle 1's slot
    assert clock.stats.overruns - overruns == 1
    # cycle 1 runs in the period the wall clock is in: the periods the stall lost (at
    # least 9 of the 10.5 ms), as many as the stall lasted, however long the host took
    lost = clock.slot(1) - 1 - skipped
    assert lost >= 9 and stalled - 2.5 <= lost <= stalled + 0.5, (lost, stalled)
    clock.start(2)  # a new phase: the slot count goes on, it does not go back
    assert clock.slot(2) == clock.slot(1) + 1


def test_a_watchdog_after_the_masters_overruns_names_the_host_as_the_likely_cause() -> None:
    from types import SimpleNamespace

    from exo_hil.can.messages import FaultBits
    from exo_hil.runtime.session import DriveFaultError, Session, SessionError

    clock = RealtimeClock(0.001)
    clock.stats.overruns, clock.skipped = 3, 41
    fake = SimpleNamespace(
        clock=clock,
        period_s=0.001,
        _faults=[FaultBits(0), FaultBits.WATCHDOG],
        longest=(0.0, (0.0,) * 4, 0.0),
    )
    hint = Session._stall_hint(fake, DriveFaultError("drive 2 went to FAULT"))  # type: ignore[arg-type]
    assert "lost 41 periods to 3 overruns" in hint and "1 ms period" in hint
    assert "longest cycle" not in hint  # none logged yet
    # with cycles logged: the longest, and the part of it that took the most
    for parts, where in [
        ((0.0011, 0.0002, 0.0001, 0.0215), "of it logging"),
        ((0.0201, 0.0002, 0.0001, 0.0025), "of it in reading the drives' statuses"),
        ((0.0001, 0.0210, 0.0001, 0.0017), "of it in the control law and its command"),
        ((0.0001, 0.0002, 0.0219, 0.0007), "of it waiting for the next slot"),
    ]:
        fake.longest = (sum(parts), parts, 0.0)
        hint = Session._stall_hint(fake, DriveFaultError("x"))  # type: ignore[arg-type]
        assert f"longest cycle 22.9 ms, {max(parts) * 1e3:.1f} ms {where}:" in hint, hint
    fake.longest = (sum(parts), parts, 0.0006)  # realtime: its processor time too
    hint = Session._stall_hint(fake, DriveFaultError("x"))  # type: ignore[arg-type]
    assert "next slot, 0.6 ms of it on the processor:" in hint, hint
    # no hint without overruns, for another fault, or for another error
    clock.stats.overruns = 0
    assert Session._stall_hint(fake, DriveFaultError("x")) == ""  # type: ignore[arg-type]
    clock.stats.overruns = 3
    assert Session._stall_hint(fake, SessionError("x")) == ""  # type: ignore[arg-type]
    fake._faults = [FaultBits(0), FaultBits(0)]
    assert Session._stall_hint(fake, DriveFaultError("x")) == ""  # type: ignore[arg-type]


@pytest.mark.parametrize("where", ["controller", "reading the statuses"])
def test_a_master_stall_with_a_watchdog_fault_audits_clean(
    where: str, vbus_dir: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The master stalls 40 ms in the run (in its controller, or before it reads its
    drives' answers): the drives' watchdog trips, they ramp their torque to zero at the
    rate limit (SS1) and report the fault at once. The report's audit must not fail
    drives that kept their limits: it holds the enabled drives' answers against the
    rate limit, not the stopping drives' reports, which the held-up master reads
    periods late (the deterministic half: ``tests/runtime/test_frame_audit.py``)."""
    from exo_hil.profiles.exo_master import DriveMaster
    from exo_hil.report.analysis import analyze
    from exo_hil.report.logfile import read_log
    from exo_hil.runtime import runner

    calls = [0]

    def stall() -> None:
        calls[0] += 1
        if calls[0] == 400:
            time.sleep(0.040)

    if where == "controller":
        real = runner.build_controller

        def stalling(cfg: object) -> object:
            ctl = real(cfg)  # type: ignore[arg-type]
            update = ctl.update

            def update_with_a_stall(obs: object) -> object:
                stall()
                return update(obs)  # type: ignore[arg-type]

            ctl.update = update_with_a_stall  # type: ignore[method-assign]
            return ctl

        monkeypatch.setattr(runner, "build_controller", stalling)
    else:
        collect = DriveMaster.collect_statuses

        def collect_after_a_stall(self: DriveMaster, timeout_s: float) -> object:
            stall()
            return collect(self, timeout_s)

        monkeypatch.setattr(DriveMaster, "collect_statuses", collect_after_a_stall)
    cfg = load_config(
        None,
        overrides={
            "bus.channel": "vcan-rtstall",
            "timing.clock": "realtime",
            "timing.duration_s": 0.8,
            "drives.stop_mode": "ss1",
        },
        environ={},
    )
    path = tmp_path / "stall.mcap"
    result = run_session(cfg, RunOptions(log_path=path, sim="process"))
    assert result.exit_code == 4 and "WATCHDOG" in result.reason, result.reason
    analysis = analyze(read_log(path))
    assert any(a.max_abs_applied > 0.05 for a in analysis.audit)  # a ramp to audit
    assert analysis.violations == 0, [
        (a.joint, a.violations_applied) for a in analysis.audit if a.violations_applied
    ]
    # the drives' own account of the trip reaches the session's log: the master's
    # silence, judged by them (its log, stamped with its cycles, cannot tell it)
    from exo_hil.log import events

    told = [e.message for e in events.read(read_log(path)) if "watchdog tripped" in e.message]
    assert told, [e.message for e in events.read(read_log(path))]
    for line in told:
        m = re.search(r"virtual exoskeleton: WARNING: .*no valid command for ([\d.]+) ms", line)
        assert m and float(m[1]) >= 20.0, line  # beyond the 20 ms timeout, to 0.1 ms
    # and the master's /timing says where in its cycle the 40 ms went
    from exo_hil.log import timing

    ts = timing.read(read_log(path))
    k = int(np.argmax(ts.cycle_time_s))
    parts = {name: float(getattr(ts, f"{name}_s")[k]) for name in timing.PARTS}
    assert ts.cycle_time_s[k] >= 0.038, parts
    stalled = "control" if where == "controller" else "read"
    assert parts[stalled] >= 0.038, parts
    assert sum(parts.values()) - parts[stalled] < 0.010, parts
    # a stall asleep is not processor time: the cycle was held off the processor
    assert 0.0 < ts.cpu_s[k] < 0.010, (ts.cpu_s[k], parts)


def test_the_summary_gives_the_masters_work_a_cycle_as_its_log_does(tmp_path: Path) -> None:
    from exo_hil.cli.run import format_summary
    from exo_hil.log import timing as timing_channel
    from exo_hil.report.logfile import read_log

    path = tmp_path / "rt.mcap"
    cfg = load_config(
        None,
        overrides={"timing.clock": "realtime", "timing.duration_s": 0.3,
                   "bus.channel": "vcan-rtwork"},
        environ={},
    )  # fmt: skip
    result = run_session(cfg, RunOptions(log_path=path, sim="inprocess"))
    assert result.exit_code == 0, result.reason
    cycles = timing_channel.read(read_log(path))
    work = cycles.cycle_time_s - cycles.slot_s
    assert len(work) >= 300 and np.all(cycles.slot_s > 0)  # realtime: every cycle waits
    assert result.work_p50_s == pytest.approx(float(np.percentile(work, 50)), abs=1e-12)
    assert result.work_p99_s == pytest.approx(float(np.percentile(work, 99)), abs=1e-12)
    assert 0 < result.work_p50_s <= result.work_p99_s
    (line,) = [x for x in format_summary(result).splitlines() if x.startswith("master work")]
    assert line == (
        f"master work p50 / p99   {result.work_p50_s * 1e3:.2f} / {result.work_p99_s * 1e3:.2f}"
        " ms of the 1 ms period (a cycle less its wait for the slot)"
    )
    assert "master work" not in format_summary(dataclasses.replace(result, clock="lockstep"))
    # its time on the processor, as its log's cpu_s against its cycles' wall time
    share = float(np.sum(cycles.cpu_s) / np.sum(cycles.cycle_time_s))
    assert result.cpu_share == pytest.approx(share, rel=1e-9) and 0.0 < share < 1.05
    assert result.cpu_share_peak == pytest.approx(result.cpu_share)  # under a second
    (line,) = [x for x in format_summary(result).splitlines() if x.startswith("master on")]
    want = (
        f"master on processor     {result.cpu_share:.0%} of the run, at most "
        f"{result.cpu_share_peak:.0%} in a second"
    )
    if result.duty_limit:  # SCHED_FIFO applied on a kernel that throttles it
        assert result.duty_limit == pytest.approx(0.85)
        want += " (its spins held under 85%, below the kernel's realtime share)"
    assert line == want
