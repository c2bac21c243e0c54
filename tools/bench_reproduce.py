"""Time the whole reproduction (``exo-hil reproduce``) and print the numbers.

    python tools/bench_reproduce.py [--jobs 2] [--duration S] [--example all] [--out DIR]

Prints the total wall time, the per-run wall times and the runtime's cost per control
cycle (trajectory wall time / cycles) of every session, and the machine's load average
at the start and the end (the per-cycle cost depends on what else runs). A benchmark,
not a test: it asserts nothing about time.
"""

from __future__ import annotations

import argparse
import os
import resource
import statistics
import sys
import tempfile
import time
from pathlib import Path


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--jobs", type=int, default=2)
    parser.add_argument("--duration", type=float, default=None, help="seconds per run [20]")
    parser.add_argument("--example", default="all", choices=("1", "2", "3", "all"))
    parser.add_argument("--out", type=Path, default=None, help="keep the output here")
    parser.add_argument("--no-plots", action="store_true")
    parser.add_argument("--reuse", action="store_true", help="re-analyse the logs in --out")
    parser.add_argument(
        "--drives",
        choices=("scalar", "bank"),
        default="scalar",
        help="the virtual drives as scalar drives (the reproduction's) or the compiled bank",
    )
    args = parser.parse_args(argv)

    from exo_hil.reproduce.pipeline import reproduce

    examples = [1, 2, 3] if args.example == "all" else [int(args.example)]
    load0 = os.getloadavg()
    with tempfile.TemporaryDirectory(prefix="bench-reproduce-") as tmp:
        out = args.out or Path(tmp)
        start = time.perf_counter()
        report = reproduce(
            examples,
            out,
            jobs=args.jobs,
            duration_s=args.duration,
            plots=not args.no_plots,
            reuse=args.reuse,
            bank=args.drives == "bank",
        )
        total = time.perf_counter() - start
    load1 = os.getloadavg()
    own = resource.getrusage(resource.RUSAGE_SELF)
    kids = resource.getrusage(resource.RUSAGE_CHILDREN)
    runs = report["runs"]
    print(f"{'run':<34} {'cycles':>7} {'µs/cycle':>9} {'run+analysis s':>15}")
    for r in runs:
        us = r["us_per_cycle"]
        print(f"{r['key']:<34} {r['run_cycles']:>7} {us or 0:>9.0f} {r['wall_s']:>15.1f}")
    per_cycle = [r["us_per_cycle"] for r in runs if r["us_per_cycle"]]
    sessions = sum(r["wall_s"] for r in runs)
    print()
    print(f"runs: {len(runs)}, cycles: {report['cycles_total']}, jobs: {args.jobs}")
    print(f"µs per cycle: median {statistics.median(per_cycle):.0f}, min {min(per_cycle):.0f}")
    print(f"sum of run+analysis times: {sessions:.1f} s (serial equivalent)")
    print(f"TOTAL wall time: {total:.1f} s   (target <= 90 s, issue 16)")
    print(
        f"CPU: workers {kids.ru_utime + kids.ru_stime:.1f} s, this process "
        f"{own.ru_utime + own.ru_stime:.1f} s (2 cores: the wall time is at least half the sum)"
    )
    print(f"load average at start {load0[0]:.2f}, at end {load1[0]:.2f} ({os.cpu_count()} CPUs)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
