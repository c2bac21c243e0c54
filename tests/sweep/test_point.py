"""One sweep point: the same session gives the same row wherever it runs (in this
process, in a session server with or without the thread limits, logged or not), a
point without ``--keep-logs`` writes no log, and a session server's frozen imports
stay frozen across its sessions."""

from __future__ import annotations

import gc
import os
from pathlib import Path
from typing import Any

import pytest

from exo_hil.sweep.point import run_point
from exo_hil.sweep.worker import THREAD_LIMITS, ask, close_server, start_server

pytestmark = pytest.mark.slow  # sessions, and session server processes

#: the columns that measure the machine, not the session
TIMING = {"point_wall_s", "point_cpu_s", "session_wall_s", "log_path"}
METRICS = ["rms_velocity", "completed", "max_abs_u", "max_abs_du", "at_rate_limit", "sign_flips"]


def _job(log_path: Path | None = None, lam: float = 2.0) -> dict[str, Any]:
    return {
        "config": "example1",
        "overrides": {
            "timing.duration_s": 0.3,
            "controller.mfacc.lam": lam,
            "drives.apply_at": "sync",
        },
        "metrics": [*METRICS, "verdict"],
        "log_path": str(log_path) if log_path is not None else None,
    }


def _metrics(row: dict[str, Any]) -> dict[str, Any]:
    return {k: v for k, v in row.items() if k not in TIMING}


def test_a_point_without_a_log_writes_none_and_its_row_is_the_logged_ones(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    import exo_hil.runtime.runner as runner

    logged = run_point(_job(tmp_path / "logs" / "p.mcap"))
    assert (tmp_path / "logs" / "p.mcap").stat().st_size > 1000
    assert logged["log_path"] == str(tmp_path / "logs" / "p.mcap")

    class NoRecorder(runner.SessionRecorder):
        def __init__(self, *args: object, **kwargs: object) -> None:
            raise AssertionError("a point without --keep-logs opened a log")

    monkeypatch.setattr(runner, "SessionRecorder", NoRecorder)
    monkeypatch.chdir(tmp_path)
    before = sorted(p for p in tmp_path.rglob("*") if p.is_file())
    bare = run_point(_job())
    assert bare["log_path"] is None
    assert sorted(p for p in tmp_path.rglob("*") if p.is_file()) == before  # no file written
    assert _metrics(bare) == _metrics(logged)
    assert bare["completed"] is True and bare["run_cycles"] == 300


def test_a_session_server_gives_the_rows_of_this_process_with_or_without_thread_limits() -> None:
    jobs = [_job(lam=2.0), _job(lam=0.6), _job(lam=2.0)]
    here = [_metrics(run_point(j)) for j in jobs]
    assert here[0] == here[2] and here[0] != here[1]  # repeatable, and λ matters
    for limits in (True, False):
        server = start_server(limits)
        try:
            environ = Path(f"/proc/{server.pid}/environ").read_bytes().split(b"\0")
            for name, value in THREAD_LIMITS.items():
                entry = f"{name}={value}".encode()
                if limits:
                    assert entry in environ
                elif name not in os.environ:
                    assert not any(e.startswith(f"{name}=".encode()) for e in environ)
            # the first job runs before the server freezes its imports, the others after
            rows = [ask(server, j) for j in jobs]
        finally:
            close_server(server)
        assert server.returncode == 0
        assert [_metrics(r) for r in rows if r is not None] == here


def test_a_session_keeps_its_processs_frozen_state_frozen_and_leaves_its_own_collectable(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    import exo_hil.runtime.session as session

    run_point(_job())  # the imports, outside the count below
    before = gc.get_freeze_count()
    # what freeze_long_lived does, undone at the end (this process runs other tests)
    monkeypatch.setattr(session, "_process_froze", True)
    gc.collect()
    gc.freeze()
    try:
        frozen = gc.get_freeze_count()
        assert frozen > before
        row = run_point(_job())
        assert row["completed"] is True
        after = gc.get_freeze_count()
        # nothing of the session's was frozen ...
        assert after <= frozen
        # ... and nothing unfrozen (that would empty it); a few frozen objects may die by
        # their reference count meanwhile (e.g. Dask's threads of an earlier test closing)
        assert after >= frozen - 1000, (frozen, after)
    finally:
        gc.unfreeze()
    monkeypatch.setattr(session, "_process_froze", False)
    run_point(_job())  # a process that froze nothing: the session freezes and unfreezes
    assert gc.get_freeze_count() == 0


def test_sessions_in_the_workers_need_worker_processes(tmp_path: Path) -> None:
    from exo_hil.errors import UsageError
    from exo_hil.sweep.runner import run_sweep
    from exo_hil.sweep.spec import parse_spec

    spec = parse_spec(
        '[sweep]\nconfig = "example1"\n[[axis]]\nkey = "controller.mfacc.lam"\nvalues = [1.0]\n',
        "s.toml",
    )
    with pytest.raises(UsageError, match="worker_processes: expected True"):
        run_sweep(spec, tmp_path / "out", isolation="inprocess", worker_processes=False)
    assert not (tmp_path / "out").exists()  # refused before anything was written
