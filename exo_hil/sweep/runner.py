"""Running a sweep on Dask distributed.

A :class:`distributed.LocalCluster` by default (worker processes with one thread
each, as many as asked, default the machine's cores), or an existing cluster given by
its scheduler's address. Every point is one task (:func:`exo_hil.sweep.worker.run_point_task`);
results are written as they come (:mod:`exo_hil.sweep.store`).

Failures: a point whose task errs, whose worker dies, or whose session's process
dies without a row is submitted once more; the second failure is recorded as a
``failed`` row with its error. On the LocalCluster the scheduler's own retry of a
task whose worker died is switched off (``allowed-failures = 0``) so that this
retry-once is the only one; an existing cluster keeps its own setting (Dask's default
lets the scheduler move a task off a dead worker up to 3 times before this one counts).
Ctrl-C (or SIGTERM) cancels what is left, closes the cluster, and writes the table of
every finished row.

The LocalCluster is lean by default (``lean``): Dask's own periodic work that a sweep
of seconds-long tasks does not use is off or slowed (:data:`LEAN_CONFIG`: the
workers' statistical profiler, work stealing, the memory manager; the system monitor,
the event-loop tick and the memory monitor checked less often), no dashboard, and
the session servers' numerical libraries on one thread. With the sessions in their
servers (the default isolation), the workers only wait for their server: they are
threads of the sweep's own process (``worker_processes=False``), no nanny and no
worker process per core; a session still cannot take a worker down (its server is
its own process). ``tools/bench_sweep.py`` measures each of these against the plain
setting, and the machine's own ceiling without Dask.
"""

from __future__ import annotations

import contextlib
import logging
import os
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TextIO

from exo_hil import __version__
from exo_hil.errors import SessionInterrupted, SweepError, UsageError
from exo_hil.sweep import store
from exo_hil.sweep.spec import Point, SweepSpec
from exo_hil.sweep.worker import ISOLATIONS, run_point_task

log = logging.getLogger(__name__)

#: Dask's periodic work that a LocalCluster of sweep sessions does without (keys of
#: ``distributed/distributed.yaml``)
LEAN_CONFIG: dict[str, Any] = {
    "distributed.worker.profile.enabled": False,
    "distributed.scheduler.work-stealing": False,
    "distributed.scheduler.active-memory-manager.start": False,
    "distributed.admin.system-monitor.interval": "5s",
    "distributed.admin.system-monitor.gil.enabled": False,
    "distributed.admin.tick.interval": "500ms",
    "distributed.worker.memory.monitor-interval": "1s",
}


@dataclass
class SweepOutcome:
    """What a sweep did."""

    total: int
    skipped: int  #: finished before (``--resume``)
    done: int = 0  #: rows written in this run (completed sessions, safe stops, failures)
    failed: int = 0  #: rows recorded as failed (after the retry)
    retried: int = 0
    wall_s: float = 0.0
    cluster_s: float = 0.0  #: starting (or connecting to) the cluster
    compute_s: float = 0.0  #: from the first submission to the last result
    results_path: Path | None = None
    maps: list[Path] = field(default_factory=list)
    rows: list[dict[str, Any]] = field(default_factory=list)
    interrupted: bool = False


def software_version() -> str:
    """exo-hil's version, with the git commit when run from a checkout."""
    here = Path(__file__).resolve().parent
    try:
        rev = subprocess.run(
            ["git", "-C", str(here), "describe", "--always", "--dirty"],
            capture_output=True,
            text=True,
            timeout=5,
            check=False,
        ).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        rev = ""
    return f"{__version__}+{rev}" if rev else __version__


class Progress:
    """Points done, failed and the time left, on ``stream`` (a bar on a terminal, else a
    line per finished point)."""

    def __init__(self, total: int, skipped: int, stream: TextIO | None = None) -> None:
        self.stream = stream if stream is not None else sys.stderr
        self.total, self.skipped = total, skipped
        self.done = self.failed = 0
        self.start = time.perf_counter()
        self.tty = bool(getattr(self.stream, "isatty", lambda: False)())

    def eta_s(self) -> float | None:
        """Seconds left at the rate of this run so far (None before the first point)."""
        if self.done == 0:
            return None
        left = self.total - self.skipped - self.done
        return (time.perf_counter() - self.start) / self.done * left

    def _eta(self) -> str:
        eta = self.eta_s()
        if eta is None:
            return "ETA ?"
        m, s = divmod(round(eta), 60)
        return f"ETA {m}:{s:02d}"

    def update(self, row: dict[str, Any] | None = None) -> None:
        """Count ``row`` (None: just redraw)."""
        if row is not None:
            self.done += 1
            self.failed += row.get("verdict") == "failed"
        finished = self.skipped + self.done
        head = f"{finished}/{self.total} done, {self.failed} failed, {self._eta()}"
        if self.tty:
            width = 30
            fill = int(width * finished / max(self.total, 1))
            self.stream.write(f"\r[{'#' * fill}{'.' * (width - fill)}] {head} ")
        elif row is not None:
            what = row.get("verdict", "?")
            if not row.get("completed") and row.get("stop_reason"):
                what += f": {row['stop_reason']}"
            self.stream.write(f"[{head}] point {row['point_index']} {what}\n")
        self.stream.flush()

    def close(self) -> None:
        """End the bar's line."""
        if self.tty:
            self.stream.write("\n")
            self.stream.flush()


def _stop_servers(client: Any, here: bool = False) -> None:
    """End the workers' session servers (they would end with their workers anyway;
    ``here``: the workers are threads of this process)."""
    from exo_hil.sweep.worker import stop_all_servers, stop_server

    if here:
        stop_all_servers()
        return
    with contextlib.suppress(Exception):  # a worker that is gone has no server to stop
        client.run(stop_server, wait=True)


class ShutdownTimeoutFilter(logging.Filter):
    """Drops asyncio's "Future exception was never retrieved" for a ``TimeoutError``.

    Tornado's ``gen.with_timeout`` (under Dask's comms and locks) leaves a future
    holding ``TimeoutError('Timeout')`` when its caller is cancelled first, as happens
    when the cluster closes while a worker's connect or wait is pending; asyncio logs
    it as an error when the future is collected, after every row is written. The
    sweep's results come through futures it does retrieve, so this record says
    nothing about them; it goes to the debug log instead. Every other record passes.
    """

    def filter(self, record: logging.LogRecord) -> bool:
        exc = record.exc_info[1] if record.exc_info else None
        if isinstance(exc, TimeoutError) and str(record.msg).startswith(
            "Future exception was never retrieved"
        ):
            log.debug("after the cluster: a Dask timeout nobody waited for: %s", exc)
            return False
        return True


_SHUTDOWN_FILTER = ShutdownTimeoutFilter()


@contextlib.contextmanager
def _client(
    scheduler: str | None, workers: int, *, lean: bool = True, worker_processes: bool = True
) -> Iterator[Any]:
    """A Dask client on ``scheduler``, or on a new LocalCluster of ``workers`` workers
    (processes with a nanny each, or threads of this process; ``lean``: with
    :data:`LEAN_CONFIG` and no dashboard)."""
    import dask
    import distributed

    dist: Any = distributed  # untyped in parts: one Any here rather than ignores
    Client, LocalCluster = dist.Client, dist.LocalCluster

    if logging.getLogger().getEffectiveLevel() > logging.DEBUG:
        logging.getLogger("distributed").setLevel(logging.WARNING)
    # kept after the sweep: asyncio logs such a future when it is collected, later
    logging.getLogger("asyncio").addFilter(_SHUTDOWN_FILTER)
    if scheduler:
        try:
            client = Client(scheduler, timeout="15s")
        except (OSError, TimeoutError) as err:
            raise SweepError(f"--scheduler {scheduler}: cannot connect: {err}") from err
        try:
            yield client
        finally:
            _stop_servers(client)
            client.close()
        return
    settings: dict[str, Any] = {
        "distributed.scheduler.allowed-failures": 0,
        "distributed.worker.daemon": True,
    }
    if lean:
        settings.update(LEAN_CONFIG)
    with dask.config.set(settings):
        cluster = LocalCluster(
            n_workers=workers,
            threads_per_worker=1,
            processes=worker_processes,
            dashboard_address=None if lean else ":0",
            silence_logs=logging.ERROR,
        )
        client = Client(cluster)
        try:
            yield client
        finally:
            _stop_servers(client, here=not worker_processes)
            client.close()
            cluster.close()


def _job(
    spec: SweepSpec, point: Point, out_dir: Path, keep_logs: bool, isolation: str, lean: bool
) -> dict[str, Any]:
    return {
        "config": spec.config,
        "overrides": dict(point.overrides),
        "metrics": list(spec.metrics),
        "log_path": str((out_dir / "logs" / f"{point.index:05d}-{point.key}.mcap").resolve())
        if keep_logs
        else None,
        "isolation": isolation,
        "thread_limits": lean,
    }


def _row(
    point: Point, spec: SweepSpec, version: str, result: dict[str, Any], attempts: int
) -> dict[str, Any]:
    row: dict[str, Any] = {
        "point_index": point.index,
        "point_key": point.key,
        "repeat": point.repeat,
        "seed": point.seed,
    }
    for name in spec.axis_names:
        row[name] = point.params[name]
    if "error" in result and "verdict" not in result:
        row.update(
            completed=False,
            exit_code=-1,
            stop_reason=str(result["error"]),
            verdict="failed",
            stable=False,
        )
        row["worker"] = result.get("worker")
    else:
        row.update({k: v for k, v in result.items() if k != "died"})
    row["attempts"] = attempts
    row["software_version"] = version
    row.setdefault("log_path", None)
    return row


def run_sweep(
    spec: SweepSpec,
    out_dir: Path,
    *,
    scheduler: str | None = None,
    workers: int | None = None,
    resume: bool = False,
    keep_logs: bool = False,
    isolation: str = "subprocess",
    lean: bool = True,
    worker_processes: bool | None = None,
    progress: Progress | None = None,
    on_row: Callable[[dict[str, Any]], None] | None = None,
) -> SweepOutcome:
    """Run every point of ``spec`` not finished yet; write rows, the table and maps.

    ``lean`` and ``worker_processes`` shape a LocalCluster (see the module's docstring;
    ``worker_processes`` None: threads when the sessions run in servers, processes when
    they run in the workers themselves)."""
    import distributed

    as_completed: Any = distributed.as_completed
    if isolation not in ISOLATIONS:
        raise UsageError(f"isolation: expected one of {', '.join(ISOLATIONS)}, got {isolation!r}")
    procs = isolation == "inprocess" if worker_processes is None else worker_processes
    if isolation == "inprocess" and not procs:
        raise UsageError(
            "worker_processes: expected True (or None) with isolation 'inprocess', whose "
            "sessions run in the workers themselves; got False"
        )
    points = spec.points()
    keys = [p.key for p in points]
    done_before = store.finished_keys(out_dir) & set(keys)
    if done_before and not resume:
        raise UsageError(
            f"--out {out_dir}: {len(done_before)} of the {len(points)} points already have "
            f"results there; use --resume to skip them, or another --out"
        )
    todo = [p for p in points if p.key not in done_before]
    outcome = SweepOutcome(total=len(points), skipped=len(done_before))
    out_dir.mkdir(parents=True, exist_ok=True)
    (out_dir / "spec.toml").write_text(_spec_text(spec), encoding="utf-8")
    bar = progress or Progress(len(points), len(done_before))
    version = software_version()
    start = time.perf_counter()
    n_workers = workers or os.cpu_count() or 1
    try:
        if todo:
            with _client(scheduler, n_workers, lean=lean, worker_processes=procs) as client:
                outcome.cluster_s = time.perf_counter() - start
                submitted = time.perf_counter()
                by_key: dict[str, Point] = {}
                attempts: dict[str, int] = {}
                futures = []
                for p in todo:
                    fut = client.submit(
                        run_point_task,
                        _job(spec, p, out_dir, keep_logs, isolation, lean),
                        key=f"exohil-point-{p.key}-0",
                        pure=False,
                        retries=0,
                    )
                    by_key[fut.key] = p
                    attempts[p.key] = 1
                    futures.append(fut)
                pending = as_completed(futures)
                for fut in pending:
                    p = by_key.pop(fut.key)
                    if fut.status == "finished":
                        result = fut.result()
                    else:
                        err = fut.exception()
                        result = {"error": f"{type(err).__name__}: {err}", "died": True}
                    fut.release()
                    if "error" in result and "verdict" not in result and attempts[p.key] == 1:
                        log.info("point %d failed (%s): running it again", p.index, result["error"])
                        attempts[p.key] = 2
                        outcome.retried += 1
                        again = client.submit(
                            run_point_task,
                            _job(spec, p, out_dir, keep_logs, isolation, lean),
                            key=f"exohil-point-{p.key}-1",
                            pure=False,
                            retries=0,
                        )
                        by_key[again.key] = p
                        pending.add(again)
                        continue
                    if result.get("exit_code") == SessionInterrupted.exit_code:
                        continue  # a session stopped by a signal is not a result: not written
                    row = _row(p, spec, version, result, attempts[p.key])
                    store.write_row(out_dir, row)
                    outcome.done += 1
                    outcome.failed += row["verdict"] == "failed"
                    bar.update(row)
                    outcome.compute_s = time.perf_counter() - submitted
                    if on_row is not None:
                        on_row(row)
    except KeyboardInterrupt:
        outcome.interrupted = True
    finally:
        bar.close()
        outcome.wall_s = time.perf_counter() - start
        outcome.rows = store.read_rows(out_dir, keys)
        outcome.results_path = store.write_results(out_dir, outcome.rows)
    if outcome.interrupted:
        raise SessionInterrupted(
            f"interrupted: {len(outcome.rows)} of {len(points)} points are in "
            f"{outcome.results_path} (--resume runs the rest)"
        )
    if spec.maps and outcome.rows:
        from exo_hil.sweep.maps import draw_maps

        outcome.maps = draw_maps(spec, outcome.rows, out_dir / "maps")
    return outcome


def _spec_text(spec: SweepSpec) -> str:
    src = Path(spec.source)
    try:
        return src.read_text(encoding="utf-8")
    except OSError:
        return f"# sweep {spec.name} (spec text not available)\n"
