"""HIL sessions end to end: in-process and across processes, tracking, limits, faults."""

from __future__ import annotations

import gc
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from exo_hil.config import load_config
from exo_hil.log import events as events_channel
from exo_hil.report.analysis import analyze
from exo_hil.report.frames import can_fields
from exo_hil.report.logfile import read_log
from exo_hil.runtime.runner import RunOptions, run_session
from exo_hil.runtime.session import SessionResult

from .hoststall import run_with_attempts
from .nonces import without_nonces

THREE_DOF = {
    "robot.joints": ["shoulder_flexion", "shoulder_abduction", "elbow_flexion"],
    "robot.node_ids": [1, 2, 3],
}

#: documented tracking bounds of these short sessions (RMS of the velocity error over
#: the run, rad/s, including the estimator's first transient), per joint
RMS_BOUND_5DOF = (0.05, 0.08, 0.08, 0.15, 0.2)
RMS_BOUND_3DOF = (0.05, 0.08, 0.08)


def _run(tmp_path: Path, overrides: dict[str, Any], name: str = "s") -> Any:
    # the built-in defaults are Example 3; a 3-DOF robot takes the first three joints'
    cfg = load_config(None, overrides=overrides, environ={})
    log = tmp_path / f"{name}.mcap"
    result = run_session(cfg, RunOptions(log_path=log, sim="inprocess"))
    return result, log


@pytest.mark.parametrize(
    ("overrides", "bound"),
    [({}, RMS_BOUND_5DOF), (THREE_DOF, RMS_BOUND_3DOF)],
    ids=["5dof", "3dof"],
)
def test_inprocess_session_tracks_within_limits(
    tmp_path: Path, overrides: dict[str, Any], bound: tuple[float, ...]
) -> None:
    result, log = _run(tmp_path, {"timing.duration_s": 2.0, **overrides})
    assert result.exit_code == 0, result.reason
    assert result.run_cycles == 2000
    assert np.all(np.array(result.rms_velocity_error) < np.array(bound)), result.rms_velocity_error
    analysis = analyze(read_log(log))
    assert not analysis.truncated
    assert analysis.violations == 0
    assert analysis.commands >= 2000
    for audit in analysis.audit:
        assert audit.max_abs_u <= audit.u_limit
        assert audit.max_abs_du <= audit.du_limit + 1e-12
    # the report's RMS, from the log, is the session's own
    assert np.allclose(analysis.rms_velocity_error, result.rms_velocity_error, atol=1e-9)


def _without_nonces(frame: tuple[int, bytes]) -> tuple[int, bytes]:
    return frame[0], without_nonces(*frame)


def test_lockstep_sessions_are_repeatable(tmp_path: Path) -> None:
    overrides = {"timing.duration_s": 0.3, "drives.encoder_noise_counts": 2.0}
    a, log_a = _run(tmp_path, overrides, "a")
    b, log_b = _run(tmp_path, overrides, "b")
    assert a.rms_velocity_error == b.rms_velocity_error
    # id, data; without the heartbeats (0x700 + node): a lockstep drive whose master
    # has been silent for a heartbeat period sends them on the wall clock (a slow
    # start-up, e.g. a long garbage collection in a test process full of objects, makes
    # some), which is behaviour, not a difference between the sessions
    frames_a = [(f[1], f[7]) for f in can_fields(read_log(log_a)) if not 0x700 < f[1] < 0x780]
    frames_b = [(f[1], f[7]) for f in can_fields(read_log(log_b)) if not 0x700 < f[1] < 0x780]
    # identical but for the random session nonces, challenges and the MACs (and CRCs)
    # over them: each session is fresh
    assert [_without_nonces(f) for f in frames_a] == [_without_nonces(f) for f in frames_b]
    assert frames_a != frames_b
    c, _ = _run(tmp_path, {**overrides, "session.seed": 5}, "c")
    assert c.rms_velocity_error != a.rms_velocity_error


def test_drive_fault_ends_in_a_safe_stop_with_a_complete_log(tmp_path: Path) -> None:
    # joint 2 moves at up to 0.79 rad/s: a 0.3 rad window is left within a second
    result, log = _run(
        tmp_path,
        {
            "timing.duration_s": 4.0,
            "drives.range_check": "on",
            "drives.position_min_rad": -0.3,
            "drives.position_max_rad": 0.3,
        },
    )
    assert result.exit_code == 4
    assert "POSITION_LIMIT" in result.reason
    session = read_log(log)
    assert not session.truncated
    events = [e.message for e in events_channel.read(session)]
    assert any("safe stop" in e for e in events)
    assert analyze(session).violations == 0


def test_drives_looser_than_the_safety_limits_are_refused(tmp_path: Path) -> None:
    result, _ = _run(tmp_path, {"limits.torque_max_nm": 5.0, "limits.torque_min_nm": -5.0})
    assert result.exit_code == 8
    assert "looser" in result.reason
    assert result.run_cycles == 0


def _exo_hil(
    *args: str, env: dict[str, str], timeout: float = 120
) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "exo_hil", *args],
        capture_output=True,
        text=True,
        timeout=timeout,
        env=env,
        check=False,
    )


def test_cross_process_session_report_and_export(tmp_path: Path, vbus_dir: Path) -> None:
    # the session across processes (``exo-hil run``, its simulator a process of its own);
    # its log read back by ``report`` and ``export`` in this process (the same commands:
    # two interpreters' start-up less), and by cantools' own CLI
    from click.testing import CliRunner

    from exo_hil.cli.main import cli

    env = dict(os.environ)
    log = tmp_path / "x.mcap"
    summary = tmp_path / "summary.json"
    run = _exo_hil(
        "run", "--duration", "0.5", "--log", str(log), "--summary-json", str(summary), env=env
    )
    assert run.returncode == 0, run.stderr
    assert "RMS vel err" in run.stdout and "limit violations        0" in run.stdout
    data = json.loads(summary.read_text())
    assert data["exit_code"] == 0 and data["run_cycles"] == 500
    report = CliRunner().invoke(cli, ["report", str(log), "--out", str(tmp_path / "fig")])
    assert report.exit_code == 0, report.output
    assert "limit violations: 0 -> PASS" in report.stdout
    for name in ("velocity.png", "velocity_error.png", "torque.png", "torque_increment.png"):
        assert (tmp_path / "fig" / name).stat().st_size > 10_000
    dump = tmp_path / "cycle.log"
    export = CliRunner().invoke(cli, ["export", str(log), "--candump", str(dump)])
    assert export.exit_code == 0, export.output
    lines = dump.read_text().splitlines()
    assert len(lines) > 500 * 7
    # a few cycles through cantools, a client that is not ours
    head = "\n".join(lines[-300:]) + "\n"
    decoded = subprocess.run(
        [sys.executable, "-m", "cantools", "decode", "dbc/exo.dbc"],
        input=head,
        capture_output=True,
        text=True,
        check=True,
        cwd=Path(__file__).resolve().parents[2],
    )
    assert "DriveStatus_N1" in decoded.stdout and "TorqueCommand" in decoded.stdout


def test_sigkill_of_the_run_leaves_a_readable_log(tmp_path: Path, vbus_dir: Path) -> None:
    log = tmp_path / "killed.mcap"
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "exo_hil",
            "run",
            "--sim",
            "inprocess",
            "--duration",
            "60",
            "--log",
            str(log),
        ],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        start_new_session=True,
    )
    try:
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline and (not log.exists() or log.stat().st_size < 400_000):
            time.sleep(0.1)
        os.kill(proc.pid, signal.SIGKILL)
    finally:
        proc.wait(10)
    session = read_log(log)
    assert session.truncated
    assert len(can_fields(session)) > 1000
    assert analyze(session).verdict == "INCOMPLETE"  # a killed session's log never PASSes
    analysis = analyze(session)
    assert analysis.violations == 0
    report = _exo_hil("report", str(log), "--no-plots", env=dict(os.environ))
    assert report.returncode == 3, report.stderr  # INCOMPLETE: no verdict (#19 item 5)
    assert "truncated" in report.stdout and "-> INCOMPLETE" in report.stdout


def test_the_reference_and_the_collector_are_dealt_with_before_the_drives_are_enabled(
    vbus_dir: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    # the deterministic half of the realtime test below: a long run's reference (200 s:
    # ~70 ms to sample at once) and the collector's start-up pass both take longer than
    # a realtime drive's 20 ms command watchdog, so both happen before the start-up
    from exo_hil.runtime.session import Session

    seen: dict[str, object] = {}
    therapy, startup = Session._therapy, Session._startup

    def sampled(self: Session) -> object:
        seen["therapy"] = True
        return therapy(self)

    def starting(self: Session) -> None:
        seen["sampled before start-up"] = seen.get("therapy", False)
        seen["frozen objects at start-up"] = gc.get_freeze_count()
        startup(self)

    monkeypatch.setattr(Session, "_therapy", sampled)
    monkeypatch.setattr(Session, "_startup", starting)
    cfg = load_config(
        "example3",
        overrides={"timing.duration_s": 0.05, "bus.channel": "vcan-gcref"},
        environ={},
    )
    res = run_session(cfg, RunOptions(log_path=None, sim="inprocess"))
    assert res.exit_code == 0, res.reason
    assert seen["sampled before start-up"] is True
    assert isinstance(seen["frozen objects at start-up"], int)
    assert seen["frozen objects at start-up"] > 1000  # the libraries, the plant, the codec
    assert gc.get_freeze_count() == 0  # and the session unfreezes them when it ends


def test_a_long_realtime_session_meets_no_watchdog_at_its_start(
    tmp_path: Path, vbus_dir: Path
) -> None:
    # End to end (the deterministic half is above): a 200 s realtime session's first
    # 500 cycles on realtime drives with a 20 ms command watchdog.
    cfg = load_config(
        "example3", overrides={"timing.duration_s": 200.0, "timing.clock": "realtime"}, environ={}
    )
    seen: list[int] = []

    def progress(k: int, total: int) -> None:
        seen.append(k)
        if k >= 500:
            os.kill(os.getpid(), signal.SIGINT)  # ends the session with a safe stop

    def attempt() -> SessionResult:
        seen.clear()
        return run_session(
            cfg, RunOptions(log_path=tmp_path / "rt.mcap", sim="process"), progress=progress
        )

    res = run_with_attempts(attempt)
    assert res.exit_code == 130, res.reason
    assert seen and seen[-1] >= 500
    assert not any("WATCHDOG" in e for e in res.events), res.events
