"""Benchmark of ``exo-hil sweep``: sessions per minute with 1 and 2 workers, against
the machine's own ceiling without Dask; Dask's overhead per point; where the cores'
time went.

    python tools/bench_sweep.py [--points 8] [--duration 2] [--config example1]
                                [--rounds 1] [--skip-plain] [--skip-inprocess]

The same sessions (``--points`` sessions of ``--duration`` s, one axis over
``controller.mfacc.lam`` so that no two points are the same session), each setting
with 1 and then 2 workers, in one run:

- **bare**: no Dask at all: one session server process (``python -m
  exo_hil.sweep.point``, the one a worker keeps) fed the jobs one after the other, then
  two servers at once fed from one queue: the machine's own 1 -> 2 process scaling for
  these sessions, the ceiling of any sweep;
- **plain**: the LocalCluster as it was (a nanny and a worker process per core, Dask's
  default configuration, a dashboard, the servers' libraries on their own threads);
- **lean, worker processes**: the same processes, with ``LEAN_CONFIG``, no dashboard,
  and one thread per numerical library in the servers;
- **lean** (the default of ``exo-hil sweep``): the lean settings with the workers as
  threads of the sweep's process (no nanny, no worker process);
- **in-process** (unless ``--skip-inprocess``): 2 workers running the sessions in the
  worker processes themselves.

Per run it prints:

- sessions per minute over the compute phase (from the first job sent to the last row
  back: each server's start and imports included, the cluster's start not) and over
  the whole sweep (the cluster's start included), and the scaling of each from 1 to 2
  workers (target >= 1.8x on 2 cores), with the share of the bare scaling it keeps;
- Dask's overhead per point: per worker, the time between its first task's start and
  its last task's end that it did not spend in a task (scheduling, the transfer of the
  job and of the result, waits for its next point), summed over the workers, per point,
  as a share of a point's task time (target <= 2 %). Not counted: the cluster's start
  (printed apart), the wait for the first task, and a worker's wait at the end for its
  partner's last point (that is the grid not dividing evenly, not Dask's cost); the
  older definition (the span from the first submission to the last result × workers,
  minus the task time) is printed next to it;
- the session server's overhead per point: task time minus the session's own time in
  the server (the JSON round trip, and the interpreter start and imports paid by each
  worker's first point);
- the session's CPU time, as a share of its wall time: a lockstep session is CPU-bound,
  so a share well under 100 % means the cores were busy with other work and the
  wall-clock scaling measures the machine's load, not the sweep; a share over 100 %
  would mean a session uses more than one core (threads), and two could not scale 2x;
  the most threads a session server had;
- where the cores' time went during the run (cores = CPU seconds / the run's wall
  time): the sessions' servers, Dask's other processes (nannies, workers), the
  benchmark's own process (the client and scheduler, and the workers when they are
  threads), everything else on the machine (the other users), and idle.

The machine's load average is printed before and after: the numbers are only
comparable within one run.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import queue
import statistics
import tempfile
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import psutil  # type: ignore[import-untyped]  # (distributed needs it)

from exo_hil.sweep.runner import Progress, run_sweep
from exo_hil.sweep.spec import parse_spec
from exo_hil.sweep.worker import ask, close_server, start_server

METRICS = ["rms_velocity", "completed", "at_rate_limit", "sign_flips", "verdict"]


def _spec_text(points: int, duration_s: float, config: str) -> str:
    lams = ", ".join(f"{0.6 + 0.05 * i:.2f}" for i in range(points))
    return f"""
[sweep]
name = "bench"
config = "{config}"
metrics = {METRICS!r}
[overrides]
"timing.duration_s" = {duration_s}
[[axis]]
key = "controller.mfacc.lam"
values = [{lams}]
"""


def worker_gaps(rows: list[dict[str, Any]]) -> float:
    """Σ over the workers of (last task end - first task start - Σ task times), s.

    A worker's tasks run one after the other (one thread), so this is the time it sat
    between tasks. Rows without the task's span (a failed point) are left out.
    """
    spans: dict[str, list[tuple[float, float]]] = {}
    for r in rows:
        start, end = r.get("task_start_s"), r.get("task_end_s")
        if start is None or end is None:
            continue
        spans.setdefault(str(r["worker"]), []).append((float(start), float(end)))
    gaps = 0.0
    for tasks in spans.values():
        busy = sum(end - start for start, end in tasks)
        gaps += max(0.0, max(e for _, e in tasks) - min(s for s, _ in tasks) - busy)
    return gaps


def tasks_per_worker(rows: list[dict[str, Any]]) -> list[int]:
    """How many of the points each worker ran (most first)."""
    counts: dict[str, int] = {}
    for r in rows:
        counts[str(r.get("worker"))] = counts.get(str(r.get("worker")), 0) + 1
    return sorted(counts.values(), reverse=True)


class CpuLedger:
    """The CPU time of this process, of its descendants by kind, and of the machine,
    over a ``with`` block (descendants sampled every 0.2 s: one that ends loses at most
    its last 0.2 s)."""

    def __init__(self) -> None:
        self.me = psutil.Process()
        self.seen: dict[int, tuple[str, float]] = {}
        self.threads = 0
        self.cpu: dict[str, float] = {}
        self.wall = 0.0
        self._stop = threading.Event()

    def _sample(self) -> None:
        for proc in self.me.children(recursive=True):
            with contextlib.suppress(psutil.Error):
                t = proc.cpu_times()
                # asked every time: a child seen between its fork and its exec still
                # has this process's command line
                server = "exo_hil.sweep.point" in " ".join(proc.cmdline())
                kind = "sessions" if server else "dask processes"
                self.seen[proc.pid] = (kind, t.user + t.system)
                if kind == "sessions":
                    self.threads = max(self.threads, proc.num_threads())

    def _loop(self) -> None:
        while not self._stop.wait(0.2):
            self._sample()

    @contextlib.contextmanager
    def measure(self) -> Iterator[CpuLedger]:
        machine0, me0 = psutil.cpu_times(), self.me.cpu_times()
        start = time.perf_counter()
        sampler = threading.Thread(target=self._loop, daemon=True)
        sampler.start()
        try:
            yield self
        finally:
            self._sample()
            self._stop.set()
            sampler.join()
            self.wall = time.perf_counter() - start
            machine1, me1 = psutil.cpu_times(), self.me.cpu_times()
            busy = (machine1.user + machine1.system + machine1.nice) - (
                machine0.user + machine0.system + machine0.nice
            )
            idle = (machine1.idle + machine1.iowait) - (machine0.idle + machine0.iowait)
            cpu = {"sessions": 0.0, "dask processes": 0.0}
            for kind, secs in self.seen.values():
                cpu[kind] += secs
            cpu["this process"] = (me1.user + me1.system) - (me0.user + me0.system)
            cpu["other users"] = max(0.0, busy - sum(cpu.values()))
            cpu["idle"] = idle
            self.cpu = cpu

    def cores(self) -> str:
        """Cores per kind over the block, one line."""
        return ", ".join(f"{k} {v / self.wall:.2f}" for k, v in self.cpu.items())


def _jobs(points: int, duration_s: float, config: str) -> list[dict[str, Any]]:
    return [
        {
            "config": config,
            "overrides": {"timing.duration_s": duration_s, "controller.mfacc.lam": 0.6 + 0.05 * i},
            "metrics": METRICS,
            "log_path": None,
        }
        for i in range(points)
    ]


def _row_figures(rows: list[dict[str, Any]], n: int) -> dict[str, Any]:
    point = sum(float(r["point_wall_s"]) for r in rows)
    cpu = sum(float(r.get("point_cpu_s") or 0.0) for r in rows)
    return {
        "points": n,
        "completed": sum(bool(r["completed"]) for r in rows),
        "point_s": point / n,
        "cpu_s": cpu / n,
        "cpu_share": cpu / point,
    }


def bare(jobs: list[dict[str, Any]], servers: int, thread_limits: bool = True) -> dict[str, Any]:
    """The sessions of ``jobs`` on ``servers`` session servers at once, no Dask: each
    server takes the next job when it has answered the last (the servers' start and
    imports included in the time, as a worker's first task pays them)."""
    todo: queue.Queue[dict[str, Any]] = queue.Queue()
    for job in jobs:
        todo.put(job)
    rows: list[dict[str, Any]] = []
    errors: list[str] = []

    def serve() -> None:
        server = start_server(thread_limits)
        try:
            while True:
                try:
                    job = todo.get_nowait()
                except queue.Empty:
                    return
                start = time.perf_counter()
                row = ask(server, job)
                if row is None or "error" in row:
                    errors.append(str(row))
                    return
                row["task_wall_s"] = time.perf_counter() - start
                rows.append(row)
        finally:
            close_server(server)

    ledger = CpuLedger()
    with ledger.measure():
        start = time.perf_counter()
        feeders = [threading.Thread(target=serve) for _ in range(servers)]
        for f in feeders:
            f.start()
        for f in feeders:
            f.join()
        wall = time.perf_counter() - start
    if errors:
        raise RuntimeError(f"bare run: a session server failed: {errors[0]}")
    n = len(jobs)
    task = sum(float(r["task_wall_s"]) for r in rows)
    return {
        "setting": "bare",
        "workers": servers,
        "wall_s": wall,
        "compute_s": wall,
        "per_min": n / wall * 60.0,
        "compute_per_min": n / wall * 60.0,
        "task_s": task / n,
        "threads": ledger.threads,
        "ledger": ledger,
        **_row_figures(rows, n),
    }


def _run(
    text: str, workers: int, setting: str, out: Path, *, isolation: str = "subprocess"
) -> dict[str, Any]:
    spec = parse_spec(text, "<bench>")
    n = len(spec.points())
    lean = setting != "plain"
    procs = {"plain": True, "lean, worker processes": True, "lean": None, "in-process": True}
    ledger = CpuLedger()
    with ledger.measure():
        start = time.perf_counter()
        outcome = run_sweep(
            spec,
            out,
            workers=workers,
            isolation=isolation,
            lean=lean,
            worker_processes=procs[setting],
            progress=Progress(n, 0, stream=open(os.devnull, "w")),  # noqa: SIM115
        )
        wall = time.perf_counter() - start
    rows = outcome.rows
    task = sum(float(r["task_wall_s"]) for r in rows)
    point = sum(float(r["point_wall_s"]) for r in rows)
    # per worker: the time between its first task's start and its last task's end
    # not spent in a task (scheduling, transfer, waits for its next point), per point
    dask_overhead = worker_gaps(rows) / n
    # the older definition: from the first submission to the last result × workers
    # (the final wait for the partner and the first task's dispatch included)
    span_overhead = max(0.0, outcome.compute_s * workers - task) / n
    return {
        "setting": setting,
        "workers": workers,
        "wall_s": wall,
        "compute_s": outcome.compute_s,
        "cluster_s": outcome.cluster_s,
        "per_min": n / wall * 60.0,
        "compute_per_min": n / outcome.compute_s * 60.0,
        "task_s": task / n,
        "dask_overhead_s": dask_overhead,
        "dask_overhead_share": dask_overhead / (task / n),
        "span_overhead_share": span_overhead / (task / n),
        "tasks_per_worker": tasks_per_worker(rows),
        "server_overhead_s": (task - point) / n,
        "threads": ledger.threads,
        "ledger": ledger,
        **_row_figures(rows, n),
    }


def _line(r: dict[str, Any]) -> str:
    text = (
        f"{r['setting']:<22} {r['workers']} worker(s): {r['compute_per_min']:6.1f} sessions/min "
        f"computing ({r['compute_s']:.1f} s), {r['per_min']:6.1f} whole (wall {r['wall_s']:.1f} s"
    )
    if "cluster_s" in r:
        text += f", cluster start {r['cluster_s']:.1f} s"
    text += (
        f"), {r['completed']}/{r['points']} completed; per point: task {r['task_s']:.2f} s, "
        f"session {r['point_s']:.2f} s, session CPU {r['cpu_s']:.2f} s = "
        f"{100 * r['cpu_share']:.0f} % of its wall time, server threads {r['threads']}"
    )
    if "dask_overhead_s" in r:
        text += (
            f"; server overhead {r['server_overhead_s']:.3f} s; Dask overhead "
            f"{r['dask_overhead_s']:.3f} s = {100 * r['dask_overhead_share']:.2f} % of a task "
            f"(first submission to last result: {100 * r['span_overhead_share']:.1f} %); "
            f"points per worker {r['tasks_per_worker']}"
        )
    return text + f"\n    cores: {r['ledger'].cores()}; {_own_cpu(r)}"


def own_cpu_per_point(r: dict[str, Any]) -> float:
    """CPU seconds per point of everything the sweep ran but the sessions (Dask's
    processes, the client, the scheduler, the workers; the cluster's start included)."""
    cpu = r["ledger"].cpu
    return float(cpu["dask processes"] + cpu["this process"]) / int(r["points"])


def _own_cpu(r: dict[str, Any]) -> str:
    own = own_cpu_per_point(r)
    return (
        f"the sweep's own CPU {own:.3f} s a point = {100 * own / r['cpu_s']:.1f} % of a session's"
    )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--points", type=int, default=8)
    ap.add_argument("--duration", type=float, default=2.0)
    ap.add_argument("--config", default="example1")
    ap.add_argument("--rounds", type=int, default=1, help="repeat every setting, interleaved")
    ap.add_argument("--skip-plain", action="store_true", help="skip the plain Dask settings")
    ap.add_argument("--skip-inprocess", action="store_true", help="skip the in-worker run")
    args = ap.parse_args()
    if args.points < 2 or args.duration <= 0 or args.rounds < 1:
        ap.error("expected --points >= 2, --duration > 0 and --rounds >= 1")
    text = _spec_text(args.points, args.duration, args.config)
    jobs = _jobs(args.points, args.duration, args.config)
    print(f"load average before: {os.getloadavg()[0]:.2f} / {os.getloadavg()[1]:.2f} (1 / 5 min)")
    print(f"cores: {os.cpu_count()}; {args.points} sessions of {args.duration:g} s, {args.config}")
    settings = ["bare"] + ([] if args.skip_plain else ["plain", "lean, worker processes"])
    settings.append("lean")
    results: dict[str, list[tuple[dict[str, Any], dict[str, Any]]]] = {s: [] for s in settings}
    with tempfile.TemporaryDirectory(prefix="bench-sweep-") as tmp:
        for rnd in range(args.rounds):
            for setting in settings:
                pair = []
                for workers in (1, 2):
                    if setting == "bare":
                        r = bare(jobs, workers)
                    else:
                        out = Path(tmp) / f"r{rnd}-{setting.replace(' ', '_')}-{workers}"
                        r = _run(text, workers, setting, out)
                    print(_line(r), flush=True)
                    pair.append(r)
                results[setting].append((pair[0], pair[1]))
            if not args.skip_inprocess and rnd == 0:
                r = _run(text, 2, "in-process", Path(tmp) / "inprocess", isolation="inprocess")
                print(_line(r), flush=True)
    print(f"load average after: {os.getloadavg()[0]:.2f} / {os.getloadavg()[1]:.2f} (1 / 5 min)")
    print("scaling 1 -> 2 workers (target >= 1.8x), computing / whole sweep, median of rounds:")
    ceiling = statistics.median(
        t["compute_per_min"] / o["compute_per_min"] for o, t in results["bare"]
    )
    for setting, pairs in results.items():
        comp = statistics.median(t["compute_per_min"] / o["compute_per_min"] for o, t in pairs)
        whole = statistics.median(t["per_min"] / o["per_min"] for o, t in pairs)
        dask = [
            100 * r["dask_overhead_share"]
            for pair in pairs
            for r in pair
            if "dask_overhead_share" in r
        ]
        text = f"  {setting:<22}: {comp:.2f}x computing, {whole:.2f}x whole"
        if setting != "bare":
            text += f"; {100 * comp / ceiling:.0f} % of the bare scaling"
            text += f"; Dask overhead {min(dask):.2f}-{max(dask):.2f} % of a task"
        cpu1 = statistics.median(o["cpu_share"] for o, _ in pairs)
        cpu2 = statistics.median(2 * t["cpu_share"] for _, t in pairs)
        text += f"; cores the sessions got {cpu1:.2f} / {cpu2:.2f}"
        # what the CPU time says, whatever the other users took: a session's CPU time
        # with 2 at once against 1 alone, and the sweep's own CPU per point
        grow = statistics.median(t["cpu_s"] / o["cpu_s"] for o, t in pairs)
        own = statistics.median(own_cpu_per_point(t) / t["cpu_s"] for _, t in pairs)
        text += f"; a session's CPU with 2 at once {100 * (grow - 1):+.0f} %"
        text += f"; the sweep's own CPU with 2 workers {100 * own:.1f} % of a session's"
        print(text)


if __name__ == "__main__":
    main()
