"""Where a session's cycles went, from its ``/timing`` channel: the cycle times, the
master's work in them, where the time went on average and in the longest cycle.

``/timing`` (``docs/log.md``) has one message per control cycle of the start move and
of the run, the cycle that ended in a stop included (the ramp-down and the safe stop
are not timed): the cycle's time and its parts in the order they are spent (the
statuses read, the control law and the command, the wait for the next slot and its
SYNC, the log), and in realtime the master thread's processor time. The master's
*work* in a cycle is the cycle less its slot wait: in realtime the period less the
work is the headroom a cycle had; in lockstep there is no slot and the work is the
cycle.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from exo_hil.log import timing as timing_channel
from exo_hil.log.timing import PART_PHRASES, PARTS, TimingSeries, processor_share


@dataclass(frozen=True)
class LongestCycle:
    """The longest cycle of a session and where its time went."""

    t_s: float  #: when it started, s after the session's first record
    cycle: int
    phase: str
    cycle_s: float
    #: :data:`~exo_hil.log.timing.PARTS` -> seconds (empty: the log has no parts)
    parts: dict[str, float]
    cpu_s: float  #: realtime: the master thread's processor time in it (0: not measured)

    def largest_part(self) -> str | None:
        """The part that took most of it (None: the log has no parts)."""
        return max(self.parts, key=self.parts.__getitem__) if self.parts else None


@dataclass(frozen=True)
class CycleTiming:
    """What ``/timing`` says of a session (its start move and its run)."""

    clock: str
    period_s: float
    cycles: int
    cycle_p50_s: float
    cycle_p99_s: float
    cycle_max_s: float
    #: the master's work a cycle (the cycle less its slot wait): median, 99th percentile
    work_p50_s: float
    work_p99_s: float
    #: cycles whose work alone outlasted the period
    work_over_period: int
    overruns: int  #: realtime: the clock's count at the last cycle (lockstep: 0)
    jitter_p50_s: float  #: realtime: how late the cycles started (lockstep: 0)
    jitter_p99_s: float
    #: the mean of each part a cycle, s (empty: a log from before the parts)
    mean_parts: dict[str, float]
    longest: LongestCycle
    #: realtime: the master on the processor, a share of the wall time, and the
    #: highest share in a second (0 in lockstep and in logs from before ``cpu_s``)
    cpu_share: float = 0.0
    cpu_share_peak: float = 0.0

    def to_json(self) -> dict[str, Any]:
        """A JSON-able dict."""
        out = dict(self.__dict__)
        out["longest"] = dict(self.longest.__dict__)
        return out


def cycle_timing(
    series: TimingSeries, *, clock: str, period_s: float, t0_ns: int
) -> CycleTiming | None:
    """The :class:`CycleTiming` of ``series`` (None: no ``/timing`` message);
    ``t0_ns`` is the log time the longest cycle's ``t_s`` counts from."""
    n = len(series.cycle)
    if n == 0:
        return None
    cycle_s = series.cycle_time_s
    parts = {name: getattr(series, f"{name}_s") for name in PARTS}
    # logs written before the parts read 0 in every one of them
    has_parts = any(bool(np.any(values)) for values in parts.values())
    work = cycle_s - parts["slot"]
    k = int(np.argmax(cycle_s))
    jitter = series.jitter_s

    def pct(values: np.ndarray[Any, Any], q: float) -> float:
        return float(np.percentile(values, q))

    share, peak = processor_share(cycle_s, series.cpu_s)

    return CycleTiming(
        clock=clock,
        period_s=period_s,
        cycles=n,
        cycle_p50_s=pct(cycle_s, 50),
        cycle_p99_s=pct(cycle_s, 99),
        cycle_max_s=float(cycle_s[k]),
        work_p50_s=pct(work, 50),
        work_p99_s=pct(work, 99),
        work_over_period=int(np.sum(work > period_s)) if has_parts else 0,
        overruns=int(series.overruns[-1]),
        jitter_p50_s=pct(jitter, 50),
        jitter_p99_s=pct(jitter, 99),
        mean_parts={name: float(np.mean(v)) for name, v in parts.items()} if has_parts else {},
        longest=LongestCycle(
            t_s=(int(series.t_ns[k]) - t0_ns) * 1e-9,
            cycle=int(series.cycle[k]),
            phase=series.phase[k],
            cycle_s=float(cycle_s[k]),
            parts={name: float(v[k]) for name, v in parts.items()} if has_parts else {},
            cpu_s=float(series.cpu_s[k]),
        ),
        cpu_share=share,
        cpu_share_peak=peak,
    )


#: a long cycle with less than this share of it on the processor was a wait (for the
#: drives, the slot, or the processor itself), not the master's own work
WAIT_SHARE = 0.25


def describe(timing: CycleTiming) -> list[str]:
    """The lines of ``exo-hil report``'s cycle timing, unindented."""

    def ms(value: float) -> str:
        return f"{value * 1e3:.3g}"

    realtime = timing.clock == "realtime"
    period = f"period {ms(timing.period_s)} ms"
    head = f"cycle timing ({timing.clock}, {period}, {timing.cycles} cycles" + (
        ")" if realtime else "; the master's wall time a cycle, no deadline)"
    )
    lines = [
        head,
        f"  cycle p50 {ms(timing.cycle_p50_s)} / p99 {ms(timing.cycle_p99_s)} / "
        f"max {ms(timing.cycle_max_s)} ms"
        + (
            f"; {timing.overruns} overruns; start lateness p50 "
            f"{timing.jitter_p50_s * 1e6:.0f} / p99 {timing.jitter_p99_s * 1e6:.0f} µs"
            if realtime
            else ""
        ),
    ]
    if not timing.mean_parts:
        topic = timing_channel.TOPIC
        lines.append(f"  (where the time went is not in this log: its {topic} has no parts)")
        return lines
    if realtime:
        lines.append(
            f"  the master's work (a cycle less its slot wait): p50 {ms(timing.work_p50_s)} / "
            f"p99 {ms(timing.work_p99_s)} ms of the {ms(timing.period_s)} ms period; "
            f"{timing.work_over_period} cycles over it"
        )
        if timing.cpu_share > 0.0:
            lines.append(
                f"  the master on the processor {timing.cpu_share:.0%} of the time, at most "
                f"{timing.cpu_share_peak:.0%} in a second (a SCHED_FIFO loop over the "
                "kernel's realtime share of a second, 95% by default, is stopped for the "
                "rest of it)"
            )
    lines.append(
        "  mean a cycle: "
        + ", ".join(f"{name} {ms(v)}" for name, v in timing.mean_parts.items() if realtime or v)
        + " ms"
    )
    longest = timing.longest
    parts = ", ".join(f"{name} {ms(v)}" for name, v in longest.parts.items() if realtime or v)
    cpu = f"; {ms(longest.cpu_s)} ms of it on the processor" if realtime else ""
    lines.append(
        f"  longest {ms(longest.cycle_s)} ms at {longest.t_s:.3f} s ({longest.phase}, "
        f"cycle {longest.cycle}): {parts} ms{cpu}"
    )
    largest = longest.largest_part()
    if realtime and largest and longest.cycle_s > timing.period_s > 0 < longest.cpu_s:
        share = longest.cpu_s / longest.cycle_s
        if share < WAIT_SHARE:
            lines.append(
                f"  (only {share:.0%} of it on the processor, most of it {PART_PHRASES[largest]}:"
                " the master was waiting or held off the processor, not working)"
            )
    return lines
