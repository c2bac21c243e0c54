"""``exo-hil sweep`` on Dask: the default LocalCluster, and a real scheduler and worker
started as separate processes, one of them killed mid-sweep."""

from __future__ import annotations

import itertools
import json
import os
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import pyarrow.parquet as pq
import pytest

from exo_hil.sweep.spec import load_spec
from exo_hil.sweep.store import finished_keys

SMOKE = Path(__file__).resolve().parents[2] / "configs" / "sweeps" / "smoke.toml"
DASK = str(Path(sys.executable).parent / "dask")


def sweep(*args: str, timeout: float = 300) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "exo_hil", "sweep", str(SMOKE), *args],
        capture_output=True,
        text=True,
        timeout=timeout,
        check=False,
    )


def check_table(out: Path) -> list[dict[str, object]]:
    """Every point of the smoke spec exactly once, each with its metrics."""
    rows = pq.read_table(out / "results.parquet").to_pylist()
    expected = [p.key for p in load_spec(SMOKE).points()]
    assert [r["point_key"] for r in rows] == expected  # none lost, none twice, in order
    assert sorted(finished_keys(out)) == sorted(expected)
    for r in rows:
        assert r["verdict"] == "stable" and r["completed"] is True
        assert r["run_cycles"] == 2000
        assert 0.0 < r["rms_velocity_max"] < 1.0  # type: ignore[operator]
        assert 0.0 <= r["at_rate_limit_max"] <= 1.0  # type: ignore[operator]
        assert r["software_version"]
    return rows


def test_smoke_sweep_on_the_default_local_cluster(tmp_path: Path) -> None:
    out = tmp_path / "out"
    res = sweep("--out", str(out), "--workers", "2", "--keep-logs")
    assert res.returncode == 0, res.stderr
    assert "4 of 4 (0 from before): 4 completed, 0 safe stops, 0 failed" in res.stdout
    rows = check_table(out)
    assert len({r["worker"] for r in rows}) == 2  # both workers took points
    for w in {r["worker"] for r in rows}:  # one thread per worker: its tasks never overlap
        spans = sorted(
            (float(str(r["task_start_s"])), float(str(r["task_end_s"])))
            for r in rows
            if r["worker"] == w
        )
        assert all(a <= b for a, b in spans)
        assert all(b <= c for (_, b), (c, _) in itertools.pairwise(spans))
    for r in rows:  # --keep-logs: the session's own log file, kept where the row says
        log = Path(str(r["log_path"]))
        assert log.parent == (out / "logs").resolve() and log.stat().st_size > 10_000
    (png,) = (out / "maps").glob("*.png")
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    # the same folder again: refused without --resume, nothing to run with it
    again = sweep("--out", str(out), "--workers", "1")
    assert again.returncode == 2 and "--resume" in again.stderr
    resumed = sweep("--out", str(out), "--workers", "1", "--resume")
    assert resumed.returncode == 0, resumed.stderr
    assert "4 of 4 (4 from before)" in resumed.stdout
    assert check_table(out) == rows


@pytest.fixture
def scheduler(tmp_path: Path) -> Iterator[tuple[str, Path]]:
    info = tmp_path / "scheduler.json"
    proc = subprocess.Popen(
        [DASK, "scheduler", "--port", "0", "--no-dashboard", "--scheduler-file", str(info)],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        start_new_session=True,
    )
    try:
        deadline = time.monotonic() + 60
        while not info.exists() or not info.read_text().strip():
            assert proc.poll() is None and time.monotonic() < deadline, "no dask scheduler"
            time.sleep(0.2)
        yield json.loads(info.read_text())["address"], info
    finally:
        os.killpg(proc.pid, signal.SIGTERM)
        proc.wait(30)


def start_worker(info: Path) -> subprocess.Popen[bytes]:
    return subprocess.Popen(
        [
            DASK,
            "worker",
            "--scheduler-file",
            str(info),
            "--nworkers",
            "1",
            "--nthreads",
            "1",
            "--no-nanny",
            "--no-dashboard",
        ],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        start_new_session=True,
    )


def test_sweep_through_a_scheduler_survives_a_killed_worker(
    tmp_path: Path, scheduler: tuple[str, Path]
) -> None:
    address, info = scheduler
    out = tmp_path / "out"
    worker = start_worker(info)
    workers = [worker]
    try:
        run = subprocess.Popen(
            [
                sys.executable,
                "-m",
                "exo_hil",
                "sweep",
                str(SMOKE),
                "--out",
                str(out),
                "--scheduler",
                address,
            ],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        deadline = time.monotonic() + 120
        while not finished_keys(out):  # the first row is in: the worker is mid-sweep
            assert run.poll() is None, run.communicate()
            assert time.monotonic() < deadline, "no row after 120 s"
            time.sleep(0.1)
        os.killpg(worker.pid, signal.SIGKILL)
        worker.wait(10)
        assert len(finished_keys(out)) < 4
        workers.append(start_worker(info))
        stdout, stderr = run.communicate(timeout=240)
        assert run.returncode == 0, stderr
        assert "4 of 4 (0 from before): 4 completed" in stdout
        rows = check_table(out)
        assert len({r["worker"] for r in rows}) == 2  # the second worker finished the sweep
    finally:
        for w in workers:
            if w.poll() is None:
                os.killpg(w.pid, signal.SIGTERM)
                w.wait(30)


def test_a_point_that_fails_twice_is_recorded_failed_with_its_error(tmp_path: Path) -> None:
    """A point whose session cannot run (its base config vanished after the spec was
    read) is run once more, then recorded as failed with the error; the sweep goes
    on and exits 1."""
    from exo_hil.sweep.runner import Progress, run_sweep
    from exo_hil.sweep.spec import parse_spec

    base = tmp_path / "base.toml"
    base.write_text((SMOKE.parents[1] / "example1.toml").read_text(), encoding="utf-8")
    spec = parse_spec(
        f'[sweep]\nconfig = "{base}"\n[[axis]]\nkey = "controller.mfacc.lam"\n'
        "values = [1.0, 2.0]\n",
        "s.toml",
    )
    base.unlink()
    with open(os.devnull, "w") as null:
        out = run_sweep(spec, tmp_path / "out", workers=1, progress=Progress(2, 0, null))
    assert out.failed == 2 and out.retried == 2 and len(out.rows) == 2
    for r in out.rows:
        assert r["verdict"] == "failed" and r["attempts"] == 2 and r["completed"] is False
        assert "base.toml" in str(r["stop_reason"])


@pytest.mark.slow
def test_ctrl_c_keeps_every_finished_row_and_resume_finishes(tmp_path: Path) -> None:
    out = tmp_path / "out"
    run = subprocess.Popen(
        [sys.executable, "-m", "exo_hil", "sweep", str(SMOKE), "--out", str(out), "--workers", "1"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    deadline = time.monotonic() + 120
    while not finished_keys(out):
        assert run.poll() is None, run.communicate()
        assert time.monotonic() < deadline, "no row after 120 s"
        time.sleep(0.1)
    run.send_signal(signal.SIGINT)
    _, stderr = run.communicate(timeout=120)
    assert run.returncode == 130, stderr
    assert "--resume" in stderr
    kept = pq.read_table(out / "results.parquet").to_pylist()
    assert 1 <= len(kept) < 4 and len(kept) == len(finished_keys(out))
    res = sweep("--out", str(out), "--workers", "1", "--resume")
    assert res.returncode == 0, res.stderr
    assert f"({len(kept)} from before)" in res.stdout
    check_table(out)


def test_the_lean_cluster_of_worker_threads_gives_the_rows_of_the_plain_one(
    tmp_path: Path,
) -> None:
    """The default LocalCluster (lean settings, the workers as threads of this process,
    a session server each) and the plain one (a nanny and a worker process each,
    Dask's defaults) give the same rows for the same points, and leave no server."""
    import psutil

    from exo_hil.sweep.runner import Progress, run_sweep
    from exo_hil.sweep.spec import parse_spec

    spec = parse_spec(
        '[sweep]\nconfig = "example1"\nmetrics = ["rms_velocity", "max_abs_du", '
        '"sign_flips", "verdict"]\n[overrides]\n"timing.duration_s" = 0.3\n'
        '[[axis]]\nkey = "controller.mfacc.lam"\nvalues = [0.6, 2.0, 5.0]\n',
        "s.toml",
    )
    timing = {"point_wall_s", "point_cpu_s", "session_wall_s", "task_wall_s"}
    timing |= {"task_start_s", "task_end_s", "worker", "software_version"}
    tables = []
    for name, lean, procs in (("lean", True, None), ("plain", False, True)):
        with open(os.devnull, "w") as null:
            out = run_sweep(
                spec,
                tmp_path / name,
                workers=2,
                lean=lean,
                worker_processes=procs,
                progress=Progress(3, 0, null),
            )
        assert out.done == 3 and out.failed == 0
        tables.append([{k: v for k, v in r.items() if k not in timing} for r in out.rows])
        servers = [
            p
            for p in psutil.Process().children(recursive=True)
            if "exo_hil.sweep.point" in " ".join(p.cmdline())
        ]
        assert servers == []  # each worker's server ended with the sweep
        if name == "lean":
            workers = {str(r["worker"]) for r in out.rows}
            assert len(workers) == 2  # two workers of this very process, told apart
            assert all(w.startswith(f"{os.uname().nodename}:{os.getpid()}/") for w in workers)
    assert tables[0] == tables[1]
    assert len({r["rms_velocity_max"] for r in tables[0]}) == 3
