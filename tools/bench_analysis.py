"""Time the analysis of a session log: each channel reader against its reference.

    python tools/bench_analysis.py [LOG ...] [--repeat 5] [--duration 20]

Without a log it records the default session (5-DOF Example 3, in-process, lockstep)
for ``--duration`` seconds first. For each log it prints, as the median of
``--repeat`` calls each on a freshly read log:

- ``/controller``: :func:`exo_hil.log.controller.read` (layout matrices) against
  :func:`~exo_hil.log.controller.read_reference` (protobuf, message by message);
- ``/joint_states`` and ``/joint_targets``: :func:`exo_hil.log.joints.read` against
  :func:`~exo_hil.log.joints.read_reference`;
- ``/timing``: :func:`exo_hil.log.timing.read` against
  :func:`~exo_hil.log.timing.read_reference`;
- ``/can`` for the limits audit: :func:`exo_hil.log.can.columns` and the batch audit
  on it against :func:`exo_hil.log.can.read` (tuples, as the audit read them before)
  and the frame-by-frame audit;
- the whole :func:`exo_hil.report.analysis.analyze` and the read of the file.

Every fast reader's result is compared with its reference's on the way (an
``AssertionError`` if they differ). A benchmark, not a test: it asserts nothing about time.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import time
from collections.abc import Callable
from functools import partial
from pathlib import Path
from typing import Any

import numpy as np

from exo_hil.config import load_config
from exo_hil.log import can as can_channel
from exo_hil.log import controller as controller_channel
from exo_hil.log import joints as joints_channel
from exo_hil.log import timing as timing_channel
from exo_hil.log.file import SessionLog, read_log
from exo_hil.report.analysis import analyze, log_codec, log_config
from exo_hil.report.frames import frame_audit
from exo_hil.runtime.runner import RunOptions, run_session


def _median_s(path: Path, call: Callable[[SessionLog], Any], repeat: int) -> tuple[float, Any]:
    times, out = [], None
    for _ in range(repeat):
        log = read_log(path)
        t0 = time.perf_counter()
        out = call(log)
        times.append(time.perf_counter() - t0)
    return statistics.median(times), out


def _same_arrays(a: dict[str, Any], b: dict[str, Any]) -> None:
    assert a.keys() == b.keys()
    for k in a:
        assert np.asarray(a[k]).tobytes() == np.asarray(b[k]).tobytes(), k


def bench(path: Path, repeat: int) -> None:
    """Print the rows for one log."""
    print(f"{path}  ({path.stat().st_size / 1e6:.1f} MB)")
    rows: list[tuple[str, float, float]] = []

    fast_t, fast = _median_s(path, controller_channel.read, repeat)
    ref_t, ref = _median_s(path, controller_channel.read_reference, repeat)
    assert fast.phase == ref.phase and np.array_equal(fast.t_ns, ref.t_ns)
    _same_arrays(fast.values, ref.values)
    rows.append(("/controller", fast_t, ref_t))

    for topic in (joints_channel.STATES, joints_channel.TARGETS):
        fast_t, fast = _median_s(path, partial(joints_channel.read, topic=topic), repeat)
        ref_t, ref = _median_s(path, partial(joints_channel.read_reference, topic=topic), repeat)
        _same_arrays(vars(fast), vars(ref))
        rows.append((topic, fast_t, ref_t))

    fast_t, fast = _median_s(path, timing_channel.read, repeat)
    ref_t, ref = _median_s(path, timing_channel.read_reference, repeat)
    assert fast.phase == ref.phase
    numbers = [k for k in vars(ref) if k != "phase"]
    _same_arrays({k: getattr(fast, k) for k in numbers}, {k: getattr(ref, k) for k in numbers})
    rows.append(("/timing", fast_t, ref_t))

    cfg = log_config(read_log(path))

    def audit(batch: bool) -> Callable[[SessionLog], Any]:
        def run(log: SessionLog) -> Any:
            return frame_audit(log, log_codec(log, cfg), list(cfg.robot.node_ids), batch=batch)

        return run

    fast_t, _ = _median_s(path, can_channel.columns, repeat)
    ref_t, _ = _median_s(path, can_channel.read, repeat)
    rows.append(("/can frames (columns vs tuples)", fast_t, ref_t))
    fast_t, fast = _median_s(path, audit(True), repeat)
    ref_t, ref = _median_s(path, audit(False), repeat)
    assert fast.commands == ref.commands and fast.undecodable == ref.undecodable
    for a, b in zip(fast.applied + fast.commanded, ref.applied + ref.commanded, strict=True):
        assert a.tobytes() == b.tobytes()
    rows.append(("limits audit (batch vs frame by frame)", fast_t, ref_t))

    print(f"  {'part':<40} {'fast ms':>9} {'reference ms':>13} {'ratio':>7}")
    for name, f, r in rows:
        print(f"  {name:<40} {1e3 * f:>9.1f} {1e3 * r:>13.1f} {r / f:>6.1f}x")
    t0 = time.perf_counter()
    read_log(path)
    read_t = time.perf_counter() - t0
    whole, _ = _median_s(path, analyze, repeat)
    print(f"  read_log {1e3 * read_t:.0f} ms; analyze (after the read) {1e3 * whole:.0f} ms")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("logs", nargs="*", type=Path)
    parser.add_argument("--repeat", type=int, default=5)
    parser.add_argument("--duration", type=float, default=20.0)
    args = parser.parse_args(argv)
    with tempfile.TemporaryDirectory(prefix="bench-analysis-") as tmp:
        logs = list(args.logs)
        if not logs:
            path = Path(tmp) / "default.mcap"
            cfg = load_config(None, overrides={"timing.duration_s": args.duration}, environ={})
            result = run_session(cfg, RunOptions(log_path=path, sim="inprocess"))
            if result.exit_code != 0:
                print(f"bench_analysis: the session failed: {result.reason}", file=sys.stderr)
                return 1
            logs = [path]
        for path in logs:
            bench(path, args.repeat)
    return 0


if __name__ == "__main__":
    sys.exit(main())
