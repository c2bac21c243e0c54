"""Which of the session's checks apply to which drive profile.

The exo profile's master supports every check of ``MASTER_CHECKS`` (bus watch, command
echo, settings digests); the cia402 and moteus masters name each one they cannot
support, and the session says so once and skips it, never with an AttributeError.
The drives' per-cycle reports (``ReportCheck``) are checked on every profile, with
the profile's own resolution as the tolerance.
"""

from __future__ import annotations

import math

import pytest

from exo_hil.can.codec import Codec
from exo_hil.can.messages import DriveState, DriveStatus, FaultBits
from exo_hil.config import load_config
from exo_hil.errors import DriveReportError
from exo_hil.profiles import drive_profile, status_lsb
from exo_hil.profiles.exo_master import DriveMaster
from exo_hil.runtime.loopback import loopback_pair
from exo_hil.runtime.monitor import ReportCheck
from exo_hil.runtime.runner import RunOptions, run_session
from exo_hil.runtime.session import MASTER_CHECKS, unsupported_checks


def _master(profile: str) -> object:
    cfg = load_config(profile, environ={})
    a, b = loopback_pair(f"checks-{profile}", fd=drive_profile(cfg).is_fd)
    try:
        return drive_profile(cfg).master(a)
    finally:
        a.shutdown()
        b.shutdown()


def test_the_exo_master_supports_every_check() -> None:
    master = _master("example3")
    assert isinstance(master, DriveMaster)
    assert unsupported_checks(master) == {}


@pytest.mark.parametrize("profile", ["cia402", "moteus"])
def test_the_other_masters_name_every_check_they_cannot_support(profile: str) -> None:
    skipped = unsupported_checks(_master(profile))
    assert set(skipped) == set(MASTER_CHECKS)
    assert all(len(why) > 20 and "has no" not in why for why in skipped.values())


def test_a_master_without_the_attributes_is_skipped_by_name_not_by_error() -> None:
    class Bare:
        last_command_counter = 0

    skipped = unsupported_checks(Bare())
    assert set(skipped) == set(MASTER_CHECKS)
    assert skipped["command echo"] == "the drive master (Bare) has no codec"
    assert "status_digests, heartbeats" in skipped["settings digests"]


@pytest.mark.parametrize("profile", ["cia402", "moteus"])
def test_a_session_says_each_skipped_check_once(profile: str) -> None:
    cfg = load_config(profile, overrides={"timing.duration_s": 0.05}, environ={})
    result = run_session(cfg, RunOptions(log_path=None, sim="inprocess"))
    assert result.exit_code == 0, result.reason
    for name in MASTER_CHECKS:
        said = [e for e in result.events if e.startswith(f"{name} not applied on these drives")]
        assert len(said) == 1, (name, result.events)
    assert result.foreign_frames == 0


def test_an_exo_session_skips_no_check() -> None:
    cfg = load_config("example3", overrides={"timing.duration_s": 0.05}, environ={})
    result = run_session(cfg, RunOptions(log_path=None, sim="inprocess"))
    assert result.exit_code == 0, result.reason
    assert not [e for e in result.events if "not applied on these drives" in e]


def _status(node: int, torque_nm: float) -> DriveStatus:
    return DriveStatus(node, 0.0, 0.0, torque_nm, DriveState.ENABLED, FaultBits.NONE, 0, 0)


@pytest.mark.parametrize("profile", ["cia402", "moteus"])
def test_reports_beyond_the_torque_limit_stop_every_profile(profile: str) -> None:
    cfg = load_config(profile, environ={})
    master = _master(profile)
    lsb = master.status_lsb  # type: ignore[attr-defined]
    tol = lsb(cfg.robot.node_ids[0], "Torque")
    assert 0 < tol < 0.01
    limit = cfg.limits.torque_max_nm[0]
    check = ReportCheck(cfg, lsb)
    n = cfg.robot.n
    nodes = cfg.robot.node_ids
    # on the limit plus one resolution step (rounding) passes ...
    check.check([_status(nodes[i], 0.0) for i in range(n)], 0)
    ok = [_status(nodes[0], limit + tol)] + [_status(nodes[i], 0.0) for i in range(1, n)]
    ReportCheck(cfg, lsb).check(ok, 0)
    # ... two steps beyond does not
    bad = [_status(nodes[0], limit + 2.5 * tol)] + [_status(nodes[i], 0.0) for i in range(1, n)]
    with pytest.raises(DriveReportError, match="outside the limits"):
        ReportCheck(cfg, lsb).check(bad, 0)


def test_the_exo_master_resolution_is_its_dbc_scale() -> None:
    master = _master("example3")
    assert isinstance(master, DriveMaster)
    codec = Codec.load("exo.dbc")
    for signal in ("Torque", "Position", "Velocity"):
        got = master.status_lsb(1, signal)
        assert math.isclose(got, status_lsb(codec, 1, signal))
        assert got > 0
