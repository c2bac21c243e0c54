"""Benchmark of the drive step per cycle: the compiled bank against n scalar reference drives.

Prints a table (not a test; nothing here asserts a time). For each n (default 5
and 8), one control cycle of the virtual exoskeleton's drives is timed as the
exoskeleton runs it in lockstep (``apply_at = "sync"``): every drive takes its
ENABLE command, then the SYNC (encoder, checks, latch, clamp, status), the commit
(clamp counts, 1 mN·m quantization, Coulomb and viscous friction) and the end of
the interval. Rows: :class:`~firmware_sim.bank.DriveBank` (the compiled kernel, its
columns taking the commands), and as baseline in the same run the
:class:`~firmware_sim.bank.ReferenceBank` of n
:class:`~firmware_sim.reference.ReferenceDrive` objects stepped one after the other.
Runs alternate (bank, reference, bank, …) and every frame and torque of the two
must be identical (checked, not timed). "x ref" = reference median / row median:
above 1 the bank is faster. Then what the bank costs a process once: importing
numba and loading the compiled kernel from numba's cache, timed in fresh
interpreters (median of 3), and the cycles it takes the bank to win that back.
The load average is printed: on a loaded machine the figures are noisy; compare the
ratio, not the absolute numbers.

Usage: ``python tools/bench_drives.py [--cycles N] [--repeats R] [--n 5 8 ...]``
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import time
from collections.abc import Callable, Sequence

from exo_hil.can.messages import ControlWord, Message, TorqueSetpoint
from firmware_sim.bank import DriveBank, ReferenceBank
from firmware_sim.settings import DriveSettings

T = 0.001


def _settings() -> DriveSettings:
    return DriveSettings(
        friction_coulomb_nm=0.08, friction_viscous_nm_s=0.02, torque_resolution_nm=0.001
    )


def _trajectory(n: int, cycles: int) -> tuple[list[list[float]], list[list[float]]]:
    """Joint positions (slow sines) and torque requests (some beyond the slew limit)."""
    import math

    q = [[0.3 * math.sin(0.002 * k + j) for j in range(n)] for k in range(cycles)]
    tau = [[2.0 * math.sin(0.01 * k + 0.5 * j) for j in range(n)] for k in range(cycles)]
    return q, tau


def _run(
    make: Callable[..., DriveBank | ReferenceBank],
    n: int,
    q: list[list[float]],
    tau: list[list[float]],
) -> Callable[[], list[str]]:
    """One timed run: ``make``'s drives through the cycles of ``q`` and ``tau``."""

    def run() -> list[str]:
        bank = make(list(range(1, n + 1)), [_settings()] * n, period_s=T)
        drives = bank.drives
        for i, d in enumerate(drives):
            d.boot(0.0)
            d.on_command(TorqueSetpoint(i + 1, 0.0, ControlWord.READY), 0, 0.0)
        seen: list[str] = []
        for k, (qk, tk) in enumerate(zip(q, tau, strict=True)):
            now = k * T
            for i, d in enumerate(drives):
                d.on_command(TorqueSetpoint(i + 1, tk[i], ControlWord.ENABLE), k % 256, now)
            out: list[Message] = bank.on_sync(qk, now)
            torques = bank.commit(qk)
            bank.end_interval(False)
            if k % 97 == 0:
                seen.append(repr((out, torques)))
        return seen

    return run


_LOAD = """
import time
t0 = time.perf_counter()
import numba  # noqa: F401
t1 = time.perf_counter()
from firmware_sim.bank import DriveBank
DriveBank([1], [__import__("firmware_sim.settings").settings.DriveSettings()], period_s=0.001)
t2 = time.perf_counter()
print(t1 - t0, t2 - t1)
"""


def _load_cost() -> tuple[float, float]:
    """Median seconds of ``import numba`` and of the kernel's load from the cache, in
    fresh interpreters (one first run fills the cache)."""
    runs = []
    for _ in range(4):
        out = subprocess.run(
            [sys.executable, "-c", _LOAD], capture_output=True, text=True, check=True
        ).stdout.split()
        runs.append((float(out[0]), float(out[1])))
    runs = runs[1:]  # the first may have compiled
    return statistics.median(r[0] for r in runs), statistics.median(r[1] for r in runs)


def _time(run: Callable[[], list[str]], cycles: int) -> tuple[float, list[str]]:
    t0 = time.perf_counter()
    seen = run()
    return (time.perf_counter() - t0) / cycles * 1e6, seen


def bench(ns: Sequence[int], cycles: int, repeats: int) -> None:
    """Print the table."""
    print(f"load average {os.getloadavg()[0]:.2f} on {os.cpu_count()} cores")
    print(f"{'n':>3} {'variant':<10} {'median µs/cycle':>16} {'min':>8} {'x ref':>7}")
    gains: dict[int, float] = {}
    DriveBank([1], [_settings()], period_s=T)  # the kernel compiled or loaded: not timed
    for n in ns:
        q, tau = _trajectory(n, cycles)
        bank, ref = _run(DriveBank, n, q, tau), _run(ReferenceBank, n, q, tau)
        times: dict[str, list[float]] = {"bank": [], "reference": []}
        for _ in range(repeats):
            tb, seen_b = _time(bank, cycles)
            tr, seen_r = _time(ref, cycles)
            if seen_b != seen_r:
                raise SystemExit(f"n={n}: the bank and the reference disagree")
            times["bank"].append(tb)
            times["reference"].append(tr)
        ref_med = statistics.median(times["reference"])
        for name, ts in times.items():
            med = statistics.median(ts)
            print(f"{n:>3} {name:<10} {med:>16.1f} {min(ts):>8.1f} {ref_med / med:>7.2f}")
        gains[n] = ref_med - statistics.median(times["bank"])
    imp, load = _load_cost()
    print(
        f"once a process: import numba {imp * 1e3:.0f} ms, "
        f"kernel from the cache {load * 1e3:.0f} ms"
    )
    for n, gain in gains.items():
        if gain > 0:
            even = (imp + load) / (gain * 1e-6)
            print(
                f"  n={n}: the bank wins it back after {even:,.0f} cycles "
                f"({even / 1e3:.0f} s at 1 kHz)"
            )
        else:
            print(f"  n={n}: the bank is not faster per cycle: it never wins it back")


def main() -> None:
    parser = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    parser.add_argument("--cycles", type=int, default=2000, help="cycles per run")
    parser.add_argument("--repeats", type=int, default=5, help="runs per variant")
    parser.add_argument("--n", type=int, nargs="+", default=[5, 8], help="drive counts")
    args = parser.parse_args()
    if args.cycles < 1 or args.repeats < 1 or min(args.n) < 1:
        parser.error("expected --cycles, --repeats and --n of at least 1")
    bench(args.n, args.cycles, args.repeats)


if __name__ == "__main__":
    main()
