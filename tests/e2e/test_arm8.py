"""The shipped 8-joint configuration (``arm8``): it loads, its schedule fits the bus,
and it runs end to end across processes with a log that audits clean; its drives
pass the conformance suite; ASMC runs it too."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from exo_hil.config import load_config
from exo_hil.data import shipped
from exo_hil.errors import ExoHilError
from exo_hil.profiles import drive_profile
from firmware_sim.models.anthropometry import JOINT_NAMES_8

#: tracking bound of the short sessions below (RMS of the velocity error over the run,
#: rad/s, the estimator's first transient included); the 20 s run reaches 0.035-0.059
RMS_BOUND = 0.15


def _exo_hil(*args: str, timeout: float = 300) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "exo_hil", *args],
        capture_output=True,
        text=True,
        timeout=timeout,
        env=dict(os.environ),
        check=False,
    )


def _wait_for_line(path: Path, text: str, proc: subprocess.Popen[bytes], timeout_s: float) -> None:
    """Wait until ``text`` shows in a child's log (fails if the child died first)."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if path.exists() and text in path.read_text(errors="replace"):
            return
        if proc.poll() is not None:
            raise AssertionError(f"{proc.args!r} exited {proc.returncode}: {path.read_text()}")
        time.sleep(0.05)
    raise AssertionError(f"{text!r} not in {path} after {timeout_s} s")


def test_arm8_ships_and_loads_as_eight_drives_on_can_fd() -> None:
    assert (shipped("configs") / "arm8.toml").is_file()
    cfg = load_config("arm8", environ={})
    assert cfg.name == "arm8" and cfg.robot.n == 8
    assert cfg.robot.joints == JOINT_NAMES_8
    assert cfg.robot.node_ids == tuple(range(1, 9))
    assert cfg.timing.period_s == 0.001
    assert cfg.plant.model == "realistic"
    for values in (
        cfg.limits.torque_max_nm,
        cfg.limits.rate_max_nm_s,
        cfg.drives.torque_limit_nm,
        cfg.controller.mfacc.gamma,
        cfg.trajectory.amplitude_rad_s,
        cfg.drives.position_min_rad,
        cfg.patient.stiffness_nm_rad,
    ):
        assert len(values) == 8
    # the drives are no looser than the limits the session keeps
    assert np.all(np.array(cfg.drives.torque_limit_nm) <= np.array(cfg.limits.torque_max_nm))
    assert np.all(np.array(cfg.drives.rate_limit_nm_s) <= np.array(cfg.limits.rate_max_nm_s))


def test_arm8_schedule_passes_the_bus_load_check() -> None:
    cfg = load_config("arm8", environ={})
    profile = drive_profile(cfg)
    assert profile.is_fd
    load = profile.check()  # raises BusLoadError over the budget
    assert load.total == pytest.approx(0.592, abs=0.001)
    assert load.total <= cfg.bus.load_budget
    # the reason for the 8 Mbit/s data phase: at 5 Mbit/s the cycle does not fit
    slow = load_config("arm8", overrides={"bus.data_bitrate": 5_000_000}, environ={})
    with pytest.raises(ExoHilError, match=r"74\.7 % exceeds the budget of 70\.0 %"):
        drive_profile(slow).check()


def test_the_gain_sweep_spec_has_the_shipped_gains_as_a_point() -> None:
    from exo_hil.sweep.spec import load_spec

    spec = load_spec(Path(str(shipped("configs"))) / "sweeps" / "arm8_gains.toml")
    assert spec.config == "arm8"
    cfg = load_config("arm8", environ={})
    shipped_gains = {
        "controller.mfacc.gamma": list(cfg.controller.mfacc.gamma),
        "controller.mfacc.lam": cfg.controller.mfacc.lam,
    }
    points = spec.points()
    assert len(points) == 6
    assert sum(all(p.overrides[k] == v for k, v in shipped_gains.items()) for p in points) == 1


def test_the_chatter_check_spec_has_the_shipped_options_as_a_case() -> None:
    """``chatter_check_arm8.toml`` (the table in docs/reproduction.md) runs what arm8
    ships: one of its cases, built as its sessions are, has every chatter option of
    the config as shipped, and the options are on."""
    from exo_hil.sweep.spec import load_spec

    def options(overrides: dict[str, object]) -> tuple[object, ...]:
        ctl = load_config("arm8", overrides=overrides, environ={}).controller
        m = ctl.mfacc
        return (
            ctl.name,
            m.velocity_filter_hz,
            m.velocity_filter_order,
            m.velocity_filter_scope,
            m.du_deadband_nm,
            m.du_deadband_carry,
        )

    spec = load_spec(Path(str(shipped("configs"))) / "sweeps" / "chatter_check_arm8.toml")
    assert spec.config == "arm8"
    ships = options({})
    assert ships[0] == "mfacc"
    assert max(ships[1]) > 0.0 and max(ships[4]) > 0.0 and ships[5]  # type: ignore[call-overload]
    cases = {
        p.params["options"]: options(dict(p.overrides)) for p in spec.points() if p.repeat == 0
    }
    assert [name for name, opts in cases.items() if opts == ships] == ["f60_x075"]
    assert cases["before"][1] == (0.0,) * 8 and cases["before"][4] == (0.0,) * 8


def test_every_trajectory_stays_inside_the_envelope_and_the_drives_window() -> None:
    """The reciprocating motion spans q0 … q0 + c·P/π on each joint."""
    cfg = load_config("arm8", environ={})
    q0 = np.array(cfg.robot.start_pose_rad)
    top = q0 + np.array(cfg.trajectory.amplitude_rad_s) * np.array(cfg.trajectory.period_s) / np.pi
    env = cfg.envelope
    assert np.all(np.array(env.position_min_rad) < q0)
    assert np.all(top < np.array(env.position_max_rad))
    assert np.all(np.array(cfg.drives.position_min_rad) < np.array(env.position_min_rad))
    assert np.all(np.array(env.position_max_rad) < np.array(cfg.drives.position_max_rad))


@pytest.mark.slow
def test_arm8_lockstep_session_across_processes_audits_clean(
    tmp_path: Path, vbus_dir: Path
) -> None:
    log, summary = tmp_path / "arm8.mcap", tmp_path / "arm8.json"
    run = _exo_hil(
        "run",
        "--config",
        "arm8",
        "--channel",
        "vcan-arm8",
        "--duration",
        "2",
        "--log",
        str(log),
        "--summary-json",
        str(summary),
    )
    assert run.returncode == 0, run.stderr
    assert "limit violations        0" in run.stdout
    data = json.loads(summary.read_text())
    assert data["exit_code"] == 0 and data["run_cycles"] == 2000
    assert data["drives_simulated"] is True
    assert data["joints"] == list(JOINT_NAMES_8)
    rms = np.array(data["rms_velocity_error"])
    assert rms.shape == (8,) and np.all(rms < RMS_BOUND), rms
    report = _exo_hil("report", str(log), "--no-plots", "--json")
    assert report.returncode == 0, report.stderr
    (analysis,) = json.loads(report.stdout)["logs"]
    assert analysis["verdict"] == "PASS" and analysis["violations"] == 0
    assert analysis["joints"] == list(JOINT_NAMES_8) and len(analysis["audit"]) == 8
    for audit in analysis["audit"]:
        assert audit["max_abs_u"] <= audit["u_limit"]
        assert audit["max_abs_du"] <= audit["du_limit"] + 1e-12
        assert audit["violations_range"] == 0 and audit["violations_speed"] == 0
        assert audit["position_min_limit"] <= audit["min_position"]
        assert audit["max_position"] <= audit["position_max_limit"]


@pytest.mark.slow
def test_arm8_drives_pass_the_conformance_suite(tmp_path: Path, vbus_dir: Path) -> None:
    from exo_hil.conformance.procs import exo_hil_cmd, spawn, stop

    fw_log = tmp_path / "firmware.log"
    fw = spawn(
        exo_hil_cmd("-v", "firmware", "--config", "arm8", "--bus", "vcan-c8", "-i", "exovcan"),
        fw_log,
    )
    try:
        _wait_for_line(fw_log, "virtual exoskeleton:", fw, 60.0)
        out = tmp_path / "conformance.json"
        res = _exo_hil(
            "conformance",
            "--config",
            "arm8",
            "--bus",
            "vcan-c8",
            "-i",
            "exovcan",
            "--json",
            str(out),
        )
    finally:
        stop(fw)
    assert res.returncode == 0, res.stdout + res.stderr
    assert "30 passed, 0 failed, 0 errors, 0 skipped" in res.stdout
    assert "drives [1, 2, 3, 4, 5, 6, 7, 8]" in res.stdout


@pytest.mark.slow
def test_asmc_runs_the_eight_joints(tmp_path: Path) -> None:
    from exo_hil.runtime.runner import RunOptions, run_session

    cfg = load_config(
        "arm8", overrides={"controller.name": "asmc", "timing.duration_s": 1.0}, environ={}
    )
    result = run_session(cfg, RunOptions(log_path=None, sim="inprocess"))
    assert result.exit_code == 0, result.reason
    assert result.run_cycles == 1000 and result.limit_violations == 0
    assert np.all(np.array(result.rms_velocity_error) < 0.5), result.rms_velocity_error
