"""``exo-hil report``'s cycle timing: what ``/timing`` says of a session, in the text,
the JSON and ``timing.png``."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from exo_hil.cli.report import format_report, report_json
from exo_hil.log import timing as timing_channel
from exo_hil.log.timing import TimingSeries, processor_share
from exo_hil.report.analysis import analyze
from exo_hil.report.logfile import read_log
from exo_hil.report.plots import plot_all
from exo_hil.report.timing import cycle_timing, describe
from exo_hil.runtime.session import SessionResult

T0_NS = 5_000_000_000


def _series(
    n: int = 1000,
    *,
    stall_at: int = 700,
    stall_part: str = "read",
    stall_s: float = 0.030,
    slot_s: float = 0.0,
    cpu_s: float = 0.0,
    parts: bool = True,
) -> TimingSeries:
    """``n`` cycles of read 0.1, control 0.2, the slot ``slot_s``, log 0.1 ms; cycle
    ``stall_at`` has ``stall_s`` more in ``stall_part`` and ``cpu_s`` of processor time."""
    columns = {
        "read": np.full(n, 1e-4),
        "control": np.full(n, 2e-4),
        "slot": np.full(n, slot_s),
        "log": np.full(n, 1e-4),
    }
    cpu = np.zeros(n)
    if stall_at < n:
        columns[stall_part][stall_at] += stall_s
        cpu[stall_at] = cpu_s
    cycle_s = sum(columns.values())
    zero = np.zeros(n)
    return TimingSeries(
        t_ns=T0_NS + 1_000_000 * np.arange(n, dtype=np.int64),
        cycle=np.arange(1, n + 1, dtype=np.int64),
        phase=["run"] * n,
        cycle_time_s=np.asarray(cycle_s, dtype=float),
        jitter_s=np.zeros(n),
        overruns=np.zeros(n, dtype=np.int64),
        read_s=columns["read"] if parts else zero,
        control_s=columns["control"] if parts else zero,
        slot_s=columns["slot"] if parts else zero,
        log_s=columns["log"] if parts else zero,
        cpu_s=cpu,
    )


def test_the_longest_cycle_and_the_mean_parts() -> None:
    t = cycle_timing(_series(), clock="lockstep", period_s=1e-3, t0_ns=T0_NS - 250_000_000)
    assert t is not None and t.cycles == 1000
    assert t.cycle_p50_s == pytest.approx(4e-4)
    assert t.cycle_max_s == pytest.approx(0.0304)
    longest = t.longest
    assert (longest.cycle, longest.phase, longest.largest_part()) == (701, "run", "read")
    assert longest.t_s == pytest.approx(0.25 + 0.700)  # from t0, not from the first cycle
    assert longest.parts == pytest.approx(
        {"read": 0.0301, "control": 2e-4, "slot": 0.0, "log": 1e-4}
    )
    assert t.mean_parts["read"] == pytest.approx(1e-4 + 0.030 / 1000)
    assert sum(t.mean_parts.values()) == pytest.approx(float(np.mean(_series().cycle_time_s)))
    assert t.work_over_period == 1  # the stalled cycle alone
    lines = describe(t)
    assert lines[0] == (
        "cycle timing (lockstep, period 1 ms, 1000 cycles; the master's wall time a cycle,"
        " no deadline)"
    )
    # lockstep: no slot, no processor time, no overruns or lateness
    assert "slot" not in "\n".join(lines) and "processor" not in "\n".join(lines)
    assert (
        lines[-1]
        == "  longest 30.4 ms at 0.950 s (run, cycle 701): read 30.1, control 0.2, log 0.1 ms"
    )


def test_realtime_names_a_cycle_held_off_the_processor() -> None:
    series = _series(stall_part="slot", slot_s=5e-4, cpu_s=0.0015)
    t = cycle_timing(series, clock="realtime", period_s=1e-3, t0_ns=T0_NS)
    assert t is not None and t.longest.largest_part() == "slot"
    text = "\n".join(describe(t))
    assert "the master's work (a cycle less its slot wait): p50 0.4 / p99 0.4 ms" in text
    assert "longest 30.9 ms at 0.700 s (run, cycle 701): read 0.1, control 0.2, slot 30.5" in text
    assert "1.5 ms of it on the processor" in text
    assert "(only 5% of it on the processor, most of it waiting for the next slot:" in text
    # a long cycle that was the master's own work is not called a wait
    busy = _series(stall_part="control", cpu_s=0.029)
    t = cycle_timing(busy, clock="realtime", period_s=1e-3, t0_ns=T0_NS)
    assert t is not None and "only" not in "\n".join(describe(t))
    assert t.work_over_period == 1


def test_the_masters_share_of_the_processor_overall_and_in_its_busiest_second() -> None:
    """2.5 s of 1 ms cycles: 40 % on the processor, but the second from 1 s to 2 s at
    96 % (a loop the kernel would stop under SCHED_FIFO): the peak shows it."""
    n = 2500
    cycle = np.full(n, 1e-3)
    cpu = np.full(n, 0.4e-3)
    cpu[1000:2000] = 0.96e-3
    overall, peak = processor_share(cycle, cpu)
    assert overall == pytest.approx((1500 * 0.4 + 1000 * 0.96) / 2500)
    assert peak == pytest.approx(0.96)
    # the last, partial window (2-2.5 s) is not a second: not counted alone
    cpu[2000:] = 1e-3
    assert processor_share(cycle, cpu)[1] == pytest.approx(0.96)
    # shorter than a second: the run is its only window
    assert processor_share(cycle[:300], cpu[:300]) == pytest.approx((0.4, 0.4))
    assert processor_share(np.zeros(0), np.zeros(0)) == (0.0, 0.0)
    # cycles of uneven length: a window is a second of wall time, not 1000 cycles
    long = np.concatenate([np.full(500, 2e-3), np.full(1000, 1e-3)])
    busy = np.concatenate([np.full(500, 1e-3), np.full(1000, 0.9e-3)])
    assert processor_share(long, busy)[1] == pytest.approx(0.5)

    series = _series(n, stall_at=n, slot_s=6e-4)
    series = TimingSeries(**{**series.__dict__, "cpu_s": cpu * 1.0})
    series.cpu_s[2000:] = 0.4e-3
    t = cycle_timing(series, clock="realtime", period_s=1e-3, t0_ns=T0_NS)
    assert t is not None and t.cpu_share_peak == pytest.approx(0.96)
    assert (
        "  the master on the processor 62% of the time, at most 96% in a second (a "
        "SCHED_FIFO loop over the kernel's realtime share"
    ) in "\n".join(describe(t))
    lockstep = cycle_timing(_series(), clock="lockstep", period_s=1e-3, t0_ns=T0_NS)
    assert lockstep is not None and lockstep.cpu_share == 0.0
    assert "on the processor" not in "\n".join(describe(lockstep))


def test_a_log_from_before_the_parts_says_so() -> None:
    t = cycle_timing(_series(parts=False), clock="lockstep", period_s=1e-3, t0_ns=T0_NS)
    assert t is not None and t.mean_parts == {} and t.longest.parts == {}
    assert t.longest.largest_part() is None
    assert describe(t)[-1] == "  (where the time went is not in this log: its /timing has no parts)"


def test_no_timing_messages_no_timing() -> None:
    empty = _series(0)
    assert cycle_timing(empty, clock="lockstep", period_s=1e-3, t0_ns=0) is None


def test_a_session_log_reports_its_cycles(
    default_log: tuple[Path, SessionResult], tmp_path: Path
) -> None:
    path, _ = default_log
    log = read_log(path)
    a = analyze(log)
    raw = timing_channel.read(log)
    assert a.timing is not None and a.timing.cycles == len(raw.cycle) >= 1000
    assert a.timing.clock == "lockstep" and a.timing.cycle_max_s == float(raw.cycle_time_s.max())
    assert set(a.timing.mean_parts) == {"read", "control", "slot", "log"}
    assert sum(a.timing.mean_parts.values()) == pytest.approx(float(raw.cycle_time_s.mean()))
    assert "  cycle timing (lockstep, period 1 ms," in format_report([a])
    as_json = json.loads(report_json([a], []))["logs"][0]["timing"]
    assert as_json["cycles"] == a.timing.cycles
    assert as_json["longest"]["cycle"] == a.timing.longest.cycle
    paths = plot_all([a], tmp_path)
    assert tmp_path / "timing.png" in paths
