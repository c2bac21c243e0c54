"""The memory and time of a session log's analysis (what ``exo-hil report`` does),
streamed against kept, in the same run.

    python tools/bench_report_memory.py [LOG ...] [--config arm8] [--duration 60]

Without a log it records one first: a lockstep, in-process session of ``--config``
for ``--duration`` seconds (a long realtime session's log, e.g. of
``exo-hil run --clock realtime --config arm8 --duration 300 --log soak.mcap``, is
the case this is about: give it as LOG).

Each log is analysed in a fresh child process per variant, so that each variant's
peak resident memory is its own (``ru_maxrss`` of the child):

- ``kept``: :func:`~exo_hil.log.file.read_log` keeps every message, then
  :func:`~exo_hil.report.analysis.analyze` decodes them (the report before
  streaming);
- ``streamed``: :func:`~exo_hil.report.analysis.read_for_analysis` decodes the
  largest topics as the file is read and keeps their columns only (what
  ``exo-hil reproduce`` and the conformance scenarios read with);
- ``report``: :func:`~exo_hil.report.analysis.read_for_report` also audits the
  ``/can`` frames as they are read and keeps no columns of them, and
  ``analyze(keep_frames=False)`` (what ``exo-hil report`` does).

The analyses must agree (the verdict, the counts, the RMS and the audit, to the
bit); the script exits 1 if they do not. A benchmark, not a test: it asserts
nothing about time or memory.
"""

from __future__ import annotations

import argparse
import json
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

VARIANTS = ("kept", "streamed", "report")


def _child(variant: str, path: Path) -> None:
    """Analyse ``path`` one way; print what it found and what it cost, as JSON."""
    from exo_hil.log.file import read_log
    from exo_hil.report.analysis import analyze, gc_paused, read_for_analysis, read_for_report

    t0 = time.perf_counter()
    with gc_paused():  # as exo-hil report does
        read = {"kept": read_log, "streamed": read_for_analysis, "report": read_for_report}
        log = read[variant](path)
        read_s = time.perf_counter() - t0
        analysis = analyze(log, keep_frames=variant != "report")
    wall_s = time.perf_counter() - t0
    peak_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    found = {
        "verdict": analysis.verdict,
        "samples": analysis.samples,
        "frames": analysis.frames,
        "commands": analysis.commands,
        "statuses": analysis.statuses,
        "undecodable": analysis.undecodable,
        "bad_messages": analysis.bad_messages,
        "rms_position_error": [float(x).hex() for x in analysis.rms_position_error],
        "rms_velocity_error": [float(x).hex() for x in analysis.rms_velocity_error],
        "audit": [{k: repr(v) for k, v in vars(j).items()} for j in analysis.audit],
        "events": analysis.events,
        "overruns": analysis.timing.overruns if analysis.timing is not None else None,
    }
    print(json.dumps({"read_s": read_s, "wall_s": wall_s, "peak_mb": peak_mb, "found": found}))


def _run(variant: str, path: Path) -> dict[str, Any]:
    out = subprocess.run(
        [sys.executable, __file__, "--child", variant, str(path)],
        capture_output=True,
        text=True,
        check=False,
    )
    if out.returncode != 0:
        raise SystemExit(f"bench_report_memory: the {variant} analysis failed:\n{out.stderr}")
    result: dict[str, Any] = json.loads(out.stdout.splitlines()[-1])
    return result


def bench(path: Path) -> bool:
    """Print the rows for one log; whether the analyses agree."""
    print(f"{path}  ({path.stat().st_size / 1e6:.1f} MB)")
    rows = {v: _run(v, path) for v in VARIANTS}
    print(f"  {'variant':<10} {'peak MB':>9} {'read s':>8} {'analysis s':>11}")
    for v, r in rows.items():
        print(f"  {v:<10} {r['peak_mb']:>9.0f} {r['read_s']:>8.2f} {r['wall_s']:>11.2f}")
    kept = rows["kept"]
    for v in VARIANTS[1:]:
        r = rows[v]
        print(
            f"  {v}/kept: peak {r['peak_mb'] / kept['peak_mb']:.2f}x, "
            f"time {r['wall_s'] / kept['wall_s']:.2f}x"
        )
    differ = [v for v in VARIANTS[1:] if rows[v]["found"] != kept["found"]]
    same = not differ
    print(
        "  the analyses agree"
        if same
        else "  THE ANALYSES DIFFER: "
        + json.dumps({v: rows[v]["found"] for v in ("kept", *differ)})[:2000]
    )
    return same


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("logs", nargs="*", type=Path)
    parser.add_argument("--config", default="arm8", help="the session to record without a LOG")
    parser.add_argument("--duration", type=float, default=60.0)
    parser.add_argument("--child", nargs=2, metavar=("VARIANT", "LOG"), help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.child:
        _child(args.child[0], Path(args.child[1]))
        return 0
    from exo_hil.config import load_config
    from exo_hil.runtime.runner import RunOptions, run_session

    with tempfile.TemporaryDirectory(prefix="bench-report-memory-") as tmp:
        logs = list(args.logs)
        if not logs:
            path = Path(tmp) / f"{args.config}.mcap"
            cfg = load_config(
                args.config, overrides={"timing.duration_s": args.duration}, environ={}
            )
            t0 = time.perf_counter()
            result = run_session(cfg, RunOptions(log_path=path, sim="inprocess"))
            if result.exit_code != 0:
                print(f"bench_report_memory: the session failed: {result.reason}", file=sys.stderr)
                return 1
            took = time.perf_counter() - t0
            print(f"recorded {args.config}, {args.duration:g} s, in {took:.1f} s")
            logs = [path]
        agree = [bench(path) for path in logs]
    return 0 if all(agree) else 1


if __name__ == "__main__":
    sys.exit(main())
