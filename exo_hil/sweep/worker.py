"""The task a Dask worker runs for one point.

Dask's workers are daemonic processes (they cannot start ``multiprocessing``
children), and a session that crashes the interpreter (a segfault in the physics
engine, memory exhaustion) would take its worker down with it. So by default each
worker keeps one session server, a plain child process (``python -m
exo_hil.sweep.point``, started with :mod:`subprocess`), and runs its points there one
after the other: the worker survives whatever a session does, the interpreter start
and the imports are paid once per worker rather than once per point
(``tools/bench_sweep.py`` measures both), and a server that dies is reported as a
point whose process died (``died``), so that the client runs it again once; the next
point starts a new server. ``isolation = "inprocess"`` runs the sessions in the
worker itself.

A server's numerical libraries get one thread each (:data:`THREAD_LIMITS`, when the
job asks for them): a session is one loop, and an idle OpenBLAS thread per server
is one more thread per core for the scheduler to place. Each Dask worker has its
own server, also when several workers share a process (a LocalCluster of threads,
whose work is only to wait for its server: :func:`exo_hil.sweep.runner.run_sweep`).
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field
from typing import IO, Any

from exo_hil.sweep.point import ERROR_PREFIX, ROW_PREFIX, run_point

ISOLATIONS = ("subprocess", "inprocess")
#: the session server's environment when the job asks for one thread per library
THREAD_LIMITS = {"OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}


@dataclass
class _Slot:
    """One Dask worker's session server (``lock``: its tasks run one at a time)."""

    lock: threading.Lock = field(default_factory=threading.Lock)
    server: subprocess.Popen[str] | None = None


_slots_lock = threading.Lock()
_slots: dict[str, _Slot] = {}


def _worker_name() -> str:
    """The Dask worker this task runs on ("" outside a worker)."""
    try:
        from distributed import get_worker

        return str(get_worker().name)
    except (ImportError, ValueError):
        return ""


def _slot(name: str) -> _Slot:
    with _slots_lock:
        return _slots.setdefault(name, _Slot())


def start_server(thread_limits: bool = True) -> subprocess.Popen[str]:
    """A new session server (``python -m exo_hil.sweep.point``), with
    :data:`THREAD_LIMITS` in its environment when ``thread_limits``."""
    extra = THREAD_LIMITS if thread_limits else {}
    return subprocess.Popen(
        [sys.executable, "-m", "exo_hil.sweep.point"],
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        stderr=subprocess.DEVNULL,
        text=True,
        bufsize=1,
        env={**os.environ, **extra, "PYTHONFAULTHANDLER": "1"},
        # out of the terminal's process group: Ctrl-C stops the sweep's client, which
        # ends the cluster; the server leaves with its worker (it never sees SIGINT)
        start_new_session=True,
    )


def ask(server: subprocess.Popen[str], job: dict[str, Any]) -> dict[str, Any] | None:
    """Send ``job`` to the server, wait for its answer (None: the server died)."""
    stdin: IO[str] | None = server.stdin
    stdout: IO[str] | None = server.stdout
    assert stdin is not None and stdout is not None
    try:
        stdin.write(json.dumps(job) + "\n")
        stdin.flush()
    except (BrokenPipeError, OSError):
        return None
    for line in stdout:
        if line.startswith(ROW_PREFIX):
            row: dict[str, Any] = json.loads(line[len(ROW_PREFIX) :])
            return row
        if line.startswith(ERROR_PREFIX):
            return {"died": False, "error": json.loads(line[len(ERROR_PREFIX) :])}
    return None


def close_server(server: subprocess.Popen[str]) -> None:
    """End ``server``: the end of its input, then a kill if it has not left in 10 s."""
    if server.poll() is None:
        assert server.stdin is not None
        server.stdin.close()
        try:
            server.wait(10)
        except subprocess.TimeoutExpired:
            server.kill()
            server.wait()


def stop_server() -> None:
    """End the session server of the worker this runs on (if any)."""
    slot = _slot(_worker_name())
    with slot.lock:
        if slot.server is not None:
            close_server(slot.server)
        slot.server = None


def stop_all_servers() -> None:
    """End every session server of this process (the workers of a LocalCluster of
    threads all live here)."""
    with _slots_lock:
        names = list(_slots)
    for name in names:
        slot = _slot(name)
        with slot.lock:
            if slot.server is not None:
                close_server(slot.server)
            slot.server = None


def run_point_task(job: dict[str, Any]) -> dict[str, Any]:
    """Run one point as ``job["isolation"]`` says; its row, or ``{"died": …, "error": …}``
    when it has none."""
    start = time.perf_counter()
    started_at = time.time()
    name = _worker_name()
    # the host, the process and the worker: several workers may share a process
    host = f"{os.uname().nodename}:{os.getpid()}" + (f"/{name}" if name else "")
    if job.get("isolation", "subprocess") == "inprocess":
        try:
            row = run_point(job)
        except Exception as err:  # an error of the point (its config), not of the worker
            return {"died": False, "error": f"{type(err).__name__}: {err}", "worker": host}
    else:
        slot = _slot(name)
        with slot.lock:
            if slot.server is None or slot.server.poll() is not None:
                slot.server = start_server(bool(job.get("thread_limits", True)))
            answer = ask(slot.server, job)
            if answer is None:
                code = slot.server.wait()
                slot.server = None
                return {
                    "died": True,
                    "error": f"the session's process died (exit code {code})",
                    "worker": host,
                }
        if "error" in answer:
            answer["worker"] = host
            return answer
        row = answer
    row["task_wall_s"] = time.perf_counter() - start
    # the task's span on the wall clock (Unix time, s): the benchmark's Dask overhead is
    # each worker's time between its first task's start and its last task's end not
    # spent in a task (tools/bench_sweep.py)
    row["task_start_s"] = started_at
    row["task_end_s"] = started_at + row["task_wall_s"]
    row["worker"] = host
    return row
