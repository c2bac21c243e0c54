"""Benchmark of the session log: its cost per 1 ms cycle and its size, against the
JSON recorder of format version 1, in one run (issue 15, item 8).

    python tools/bench_log.py [--duration 5] [--repeat 5] [--live-rounds 3] [--compression zstd]
                              [--profile N]

A default session (example3: 5 joints, FFDL-MFACC, in-process drives) runs once with
a recorder that keeps every call the session makes on it (frames, joint states,
controller, drives, timing, events). The calls are then replayed, in order and with
the same frame objects, into

- ``v2``: :class:`exo_hil.runtime.recorder.SessionRecorder` (foxglove-sdk's MCAP
  writer, protobuf channels serialised by hand);
- ``v1 JSON``: a copy of the recorder this replaced (hand-formatted JSON records on a
  lean MCAP writer of its own, kept as the baseline only in ``bench_log_v1.py``),
  fed with the same calls converted to its API as the session of that time made them.

The capture, the replays and the ``--live`` sessions are in ``bench_log_replay.py``;
this module runs them and prints the report.

Printed per recorder: CPU µs of the whole log per cycle (the process's CPU time, all
its threads, so that a loaded machine's waiting does not count; best of ``--repeat``,
the recorders alternating), the same minus the replay of the same calls into
:class:`~exo_hil.runtime.recorder.NullRecorder` (what ``--log none`` costs: the calls
themselves and this replay's loop, so the difference is what the log adds to a
cycle), the file's MB per minute of session, and v1/v2. Target: v2 ≤ 25 µs per cycle
(the difference). The methods are bound before the clock starts. The machine is
shared: compare the ratio of the same run, not the absolute figures of two runs.

``--live-rounds`` sessions without and with a viewer (a plain ``websockets`` client
in its own process, speaking Foxglove's WebSocket protocol, subscribed to every
advertised channel), alternating: per session the run phase's wall time per cycle and
the session process's CPU time per cycle (the SDK's sending threads count; the
viewer's process does not), with the median and best of each, and the median of the
pairs' ratios (the sessions run AB BA AB … after a warm-up). Target: within 5 %.
On a loaded machine the wall time swings far more than 5 % between two sessions of
the same kind; the CPU time does not.
"""

from __future__ import annotations

import argparse
import os
import tempfile
from collections.abc import Sequence
from pathlib import Path

import numpy as np
from bench_log_replay import (
    Call,
    capture,
    live_cycle_times,
    profile_v2,
    replay_null,
    replay_v1,
    replay_v2,
)

from exo_hil.config import load_config


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--duration", type=float, default=5.0, help="session length, s")
    parser.add_argument("--repeat", type=int, default=5, help="replays per recorder (best)")
    parser.add_argument(
        "--live-rounds", type=int, default=3, help="sessions without and with a viewer, each"
    )
    parser.add_argument(
        "--compression",
        choices=("zstd", "lz4", "none"),
        default="zstd",
        help="the v2 log's chunk compression (log.compression; default zstd)",
    )
    parser.add_argument(
        "--profile",
        type=int,
        default=0,
        metavar="N",
        help="also print the N functions of the v2 replay called most per cycle (cProfile)",
    )
    args = parser.parse_args(argv)
    cfg = load_config(None, environ={})
    calls = capture(args.duration)
    cycles = sum(1 for name, _, _ in calls if name == "timing")
    print(f"session: {args.duration:g} s, {cycles} cycles, {len(calls)} recorder calls, "
          f"{sum(1 for c in calls if c[0] == 'frame')} frames; load average "
          f"{os.getloadavg()[0]:.1f} on {os.cpu_count()} cores")  # fmt: skip

    def v2(calls: list[Call], path: Path, joints: Sequence[str]) -> float:
        return replay_v2(calls, path, joints, args.compression)

    replays = (("v1 JSON (baseline)", replay_v1), (f"v2 protobuf, {args.compression}", v2))
    best = {label: float("inf") for label, _ in replays}
    size = {label: 0 for label, _ in replays}
    no_log = float("inf")
    with tempfile.TemporaryDirectory() as d:
        for k in range(args.repeat):  # alternating, so that a change of load hits both
            no_log = min(no_log, replay_null(calls))
            for label, replay in replays:
                path = Path(d) / f"{label[:2]}-{k}.mcap"
                best[label] = min(best[label], replay(calls, path, cfg.robot.joints))
                size[label] = path.stat().st_size
    minutes = cycles * cfg.timing.period_s / 60.0
    null_us = no_log / cycles * 1e6
    print(f"the same calls into NullRecorder (--log none): {null_us:.1f} µs / cycle")
    print(f"{'recorder':<22}{'CPU µs / cycle':>15}{'minus --log none':>18}{'MB / min':>10}")
    rows = []
    for label, _ in replays:
        us = best[label] / cycles * 1e6  # CPU time of the process
        rows.append((us, us - null_us, size[label] / 1e6 / minutes))
        print(f"{label:<22}{us:>15.1f}{us - null_us:>18.1f}{rows[-1][2]:>10.2f}")
    (_, v1_net, v1_mb), (v2_us, v2_net, v2_mb) = rows
    verdict = "meets" if v2_net <= 25.0 else "misses"
    print(f"v2 is {v1_net / v2_net:.1f}× cheaper than v1 and {v1_mb / v2_mb:.1f}× smaller; "
          f"the log costs {v2_net:.1f} µs per cycle ({v2_us:.1f} with the calls themselves): "
          f"{verdict} the 25 µs target")  # fmt: skip
    if args.profile > 0:
        with tempfile.TemporaryDirectory() as d:
            rows3 = profile_v2(calls, Path(d) / "profile.mcap", cfg.robot.joints, args.compression)
        total = sum(row[0] for row in rows3)
        print(f"\nv2 under cProfile: {total:.1f} Python-level calls per cycle; the most called:")
        for per_cycle, own_us, where in rows3[: args.profile]:
            print(f"{per_cycle:8.2f} / cycle {own_us:8.2f} µs (profiled)  {where}")
    if args.live_rounds > 0:
        rows2 = live_cycle_times(args.duration, args.live_rounds)
        print("\n--live: in-process sessions, the log written, without and with a viewer")
        print(f"{'':<12}{'wall µs / run cycle':>20}{'CPU µs / cycle':>16}")
        for label, wall, cpu, got in rows2:
            extra = ""
            if got is not None:
                per_topic, decoded = got
                extra = f"  (received {sum(per_topic.values())} messages on "
                extra += f"{len(per_topic)} topics, {decoded} /joint_states decoded)"
            print(f"{label:<12}{wall:>20.1f}{cpu:>16.1f}{extra}")
        for i, what in ((1, "wall time per run cycle"), (2, "CPU time per cycle")):
            for stat, fn in (("median", np.median), ("best", np.min)):
                got = {
                    label: float(fn([row[i] for row in rows2 if row[0] == label]))
                    for label in ("no viewer", "viewer")
                }
                change = got["viewer"] / got["no viewer"] - 1.0
                print(f"{stat} {what}: {got['no viewer']:.1f} µs without, {got['viewer']:.1f}"
                      f" µs with a viewer ({change:+.1%}; target within 5 %)")  # fmt: skip
            ratios: list[float] = []
            for a, b in zip(rows2[0::2], rows2[1::2], strict=True):
                with_, without = (a, b) if a[0] == "viewer" else (b, a)
                w, wo = (with_[1], without[1]) if i == 1 else (with_[2], without[2])
                ratios.append(w / wo - 1.0)
            each = ", ".join(f"{r:+.0%}" for r in ratios)
            print(f"paired {what}: with a viewer / without, median {np.median(ratios):+.1%}"
                  f" over {len(ratios)} pairs ({each})")  # fmt: skip
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
