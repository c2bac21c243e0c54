"""tools/bench_run.py's attribution of a realtime session's longest cycles: the three
longest cycles of the log's ``/timing`` channel, each with the controller's step of
the same cycle from ``/controller`` (a long cycle with a short step was lost outside
the control law) and that cycle's parts from ``/timing`` (where it was lost)."""

from __future__ import annotations

import re
from pathlib import Path

from exo_hil.log import controller as controller_channel
from exo_hil.log import timing as timing_channel
from exo_hil.log.file import read_log
from exo_hil.runtime.session import SessionResult

from .conftest import load_tool


def test_the_longest_cycles_carry_the_controller_step_of_their_cycle(
    default_log: tuple[Path, SessionResult],
) -> None:
    module = load_tool("bench_run")
    path, _ = default_log
    line = module.longest_cycles(path)
    found = re.findall(
        r"([\d.]+) ms at [\d.]+ s \((\w+); controller step ([\d.]+) ms; "
        r"read ([\d.]+), control ([\d.]+), slot ([\d.]+), log ([\d.]+) ms\)",
        line,
    )
    assert line.startswith("longest cycles: ") and len(found) == 3, line
    log = read_log(path)
    ts = timing_channel.read(log)
    top = sorted((float(c) for c in ts.cycle_time_s), reverse=True)[:3]
    assert [float(ms) for ms, *_ in found] == [round(c * 1e3, 1) for c in top]
    steps = {}
    for t_ns, data in log.raw("/controller"):
        rec = controller_channel.record(t_ns, data)
        steps[rec.cycle] = rec.solve_time_s
    by_time = {float(c): int(k) for c, k in zip(ts.cycle_time_s, ts.cycle, strict=True)}
    row = {float(c): i for i, c in enumerate(ts.cycle_time_s)}
    for (_, _, step, *where), c in zip(found, top, strict=True):
        assert float(step) == round(steps[by_time[c]] * 1e3, 2)
        # the parts of that same cycle, in /timing's order
        i = row[c]
        expected = [round(float(getattr(ts, f"{n}_s")[i]) * 1e3, 2) for n in timing_channel.PARTS]
        assert [float(w) for w in where] == expected
