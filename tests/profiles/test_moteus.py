"""The moteus profile: frames byte for byte (and as the mjbots library reads them),
the virtual drives frame by frame, the DBC, bus load, the conformance suite with
every defect switch, and a session audited by ``report``."""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
from pathlib import Path

import cantools
import pytest
from hypothesis import given
from hypothesis import strategies as st

from exo_hil.can.codec import Codec
from exo_hil.can.errors import BusLoadError
from exo_hil.config import load_config
from exo_hil.conformance import Harness, Status, SuiteResult, run_suite
from exo_hil.profiles import drive_profile
from exo_hil.profiles import moteus_frames as m
from exo_hil.profiles.moteus_dbc import dbc_text
from exo_hil.profiles.moteus_frames import INT8, INT16, INT32, Mode, Register
from exo_hil.runtime.exoskeleton_spec import exoskeleton_spec
from exo_hil.runtime.loopback import loopback_pair
from firmware_sim.defects import DEFECT_NAMES
from firmware_sim.profiles.moteus import MoteusExoskeleton

moteus = pytest.importorskip("moteus")
DBC = Path(__file__).parents[2] / "dbc" / "moteus.dbc"


def test_golden_command_and_query() -> None:
    c = m.command(3, Mode.POSITION, torque_nm=0.5, max_torque_nm=10, timeout_s=0.02,
                  velocity_limit_rev_s=1.0)  # fmt: skip
    assert (c.arbitration_id, c.is_extended_id, c.is_fd, c.bitrate_switch) == (3, False, True, True)
    assert bytes(c.data) == bytes.fromhex(
        "01000a" "080920" "00000080" "00000000" "f4010000" "00000000" "00000000"
        "10270000" "00000080" "204e0000" "a0860100" "505050505050"
    )  # fmt: skip
    q = m.query(3)
    assert (q.arbitration_id, q.is_extended_id, bytes(q.data)) == (
        0x8003,
        True,
        bytes.fromhex("11001b01110f"),
    )
    r = m.reply_frame(3, m.reply(Register.MODE, INT8, [10]))
    assert (r.arbitration_id, bytes(r.data)) == (0x300, bytes.fromhex("21000a"))
    assert m.varuint(300) == b"\xac\x02"


def test_the_moteus_library_reads_our_frames() -> None:
    c = m.command(1, Mode.POSITION, torque_nm=-1.234, max_torque_nm=2.5, timeout_s=0.05,
                  velocity_limit_rev_s=0.75)  # fmt: skip
    parsed = moteus.protocol.parse_registers(bytes(c.data))
    assert parsed.command[Register.MODE] == 10
    assert math.isnan(parsed.command[Register.COMMAND_POSITION])
    assert parsed.command[Register.COMMAND_FEEDFORWARD_TORQUE] == pytest.approx(-1.234)
    assert parsed.command[Register.COMMAND_KP_SCALE] == 0.0
    assert parsed.command[moteus.Register.COMMAND_POSITION_MAX_TORQUE] == pytest.approx(2.5)
    assert parsed.command[Register.COMMAND_TIMEOUT] == pytest.approx(0.05)
    assert parsed.command[Register.COMMAND_VELOCITY_LIMIT] == pytest.approx(0.75)
    query = moteus.protocol.parse_registers(bytes(m.query(1).data)).query
    assert sorted(query) == sorted(
        [(0, INT8), (1, INT32), (2, INT32), (3, INT32), (Register.FAULT, INT8)]
    )


def test_we_read_the_moteus_library_frames() -> None:
    c = moteus.Controller(id=2)
    cmd = c.make_position(position=math.nan, velocity=0.0, feedforward_torque=0.7,
                          kp_scale=0.0, kd_scale=0.0, maximum_torque=3.0, query=True)  # fmt: skip
    writes = m.registers(cmd.data, "write")
    assert writes[Register.MODE] == Mode.POSITION
    assert writes[Register.COMMAND_FEEDFORWARD_TORQUE] == pytest.approx(0.7, abs=0.01)
    assert writes[Register.COMMAND_MAX_TORQUE] == pytest.approx(3.0, abs=0.01)
    reads = [s for s in m.parse(c.make_query().data) if s.kind == "read"]
    assert any(s.start <= Register.POSITION < s.start + s.count for s in reads)


@given(st.sampled_from([INT8, INT16, INT32]), st.floats(-100, 100))
def test_scaled_registers_round_trip_within_one_step(resolution: int, value: float) -> None:
    raw = m.to_raw(Register.TORQUE, resolution, value)
    scale = m.SCALES[Register.TORQUE][resolution]
    back = m.from_raw(Register.TORQUE, resolution, raw)
    saturated = abs(value / scale) > (127, 32767, 2147483647)[resolution]
    assert saturated or abs(back - value) <= scale / 2 + 1e-9


def test_nan_is_the_integer_minimum() -> None:
    assert m.to_raw(Register.COMMAND_POSITION, INT16, math.nan) == -32768
    assert math.isnan(m.from_raw(Register.COMMAND_POSITION, INT32, -(1 << 31)))


def test_bad_payloads_are_refused() -> None:
    with pytest.raises(m.ProtocolError, match="unknown subframe"):
        list(m.parse(b"\x60\x00"))
    with pytest.raises(m.ProtocolError, match="past the end"):
        list(m.parse(b"\x09\x22\x01"))


def test_shipped_dbc_is_the_generated_one_and_decodes() -> None:
    assert DBC.read_text(encoding="utf-8") == dbc_text()
    db = cantools.database.load_file(str(DBC))
    c = m.command(5, Mode.POSITION, torque_nm=0.25, max_torque_nm=10, timeout_s=0.02)
    got = db.decode_message(5, bytes(c.data))
    assert got["Mode"] == 10 and got["FeedforwardTorque"] == pytest.approx(0.25)
    reply = m.reply(Register.MODE, INT8, [10]) + m.reply(Register.POSITION, INT32,
                                                         [0.5, -0.25, 1.5]) + m.reply(
        Register.FAULT, INT8, [0]
    )  # fmt: skip
    frame = m.reply_frame(5, reply)
    assert db.get_message_by_frame_id(0x500).is_fd
    out = db.decode_message(0x500, bytes(frame.data))
    assert (out["Position"], out["Velocity"], out["Torque"]) == pytest.approx((0.5, -0.25, 1.5))


def test_bus_load_says_what_fits() -> None:
    cfg = load_config("example3", overrides={"drives.profile": "moteus"})
    with pytest.raises(BusLoadError, match=r"146\.3 % .* 5 joints at ≤ 478 Hz, or ≤ 2 joints"):
        drive_profile(cfg).check()
    assert drive_profile(load_config("moteus")).check().total == pytest.approx(0.585, abs=1e-3)


# ----------------------------------------------------------------- virtual drives
def _rig() -> MoteusExoskeleton:
    cfg = load_config("moteus", overrides={"timing.duration_s": 1.0})
    return MoteusExoskeleton(None, exoskeleton_spec(cfg))


def _reply(frames: list) -> dict[int, float]:  # type: ignore[type-arg]
    (frame,) = frames
    return m.registers(bytes(frame.data), "reply")


def test_virtual_moteus_answers_a_query_and_clamps() -> None:
    exo = _rig()
    got = _reply(exo.process(m.query(2)))
    assert got[Register.MODE] == Mode.STOPPED and got[Register.FAULT] == 0
    assert exo.process(m.command(2, Mode.POSITION, torque_nm=30.0, max_torque_nm=0.2)) == []
    for _ in range(10):
        exo.process(m.command(2, Mode.POSITION, torque_nm=30.0, max_torque_nm=0.2))
        got = _reply(exo.process(m.query(2)))
    assert got[Register.MODE] == Mode.POSITION
    assert got[Register.TORQUE] == pytest.approx(0.2)  # the command's max torque
    unknown = exo.process(m.frame(0, 2, m.read(0x123, INT8, 1), reply_wanted=True))
    assert bytes(unknown[0].data)[:3] == b"\x31\xa3\x02"  # read error, register 0x123


def test_virtual_moteus_watchdog_is_the_timeout_mode() -> None:
    exo = _rig()
    exo.process(m.command(1, Mode.POSITION, torque_nm=0.1, max_torque_nm=1.0))
    for _ in range(12):  # queries only: 30 ms > the 20 ms watchdog
        got = _reply(exo.process(m.query(1)))
    assert got[Register.MODE] == Mode.TIMEOUT
    exo.process(m.command(1, Mode.STOPPED))
    assert _reply(exo.process(m.query(1)))[Register.MODE] == Mode.STOPPED  # stop clears it


# ------------------------------------------------------------------ conformance
EXPECTED: dict[str, set[str]] = {
    "torque_clamp_off": {"TRQ-AMP-01"},
    "slew_clamp_off": {"TRQ-AMP-01"},
    "watchdog_off": {"WDG-01"},
    "e2e_check_off": set(),
    "mac_check_off": set(),
    "estop_ignored": set(),
    "fault_latch_off": set(),
}


def _suite(defect: str | None) -> SuiteResult:
    cfg = load_config("moteus", environ={})
    a, b = loopback_pair("moteus-mutation", fd=True)
    exo = MoteusExoskeleton(
        b,
        exoskeleton_spec(cfg),
        defects=[defect] if defect else [],
        environ={"EXOHIL_ALLOW_DEFECTS": "1"},
    )
    try:
        h = Harness(a, Codec.load(cfg.bus.dbc), cfg.robot.node_ids, period_s=cfg.timing.period_s,
                    pace=False, service=exo.poll, profile=drive_profile(cfg))  # fmt: skip
        return run_suite(h, cfg, channel="moteus-mutation", interface="loopback")
    finally:
        exo.close()
        a.shutdown()
        b.shutdown()


@pytest.mark.conformance
@pytest.mark.parametrize("defect", [None, *DEFECT_NAMES])
def test_conformance_on_moteus(defect: str | None) -> None:
    suite = _suite(defect)
    bad = {r.id for r in suite.results if r.status in (Status.FAIL, Status.ERROR)}
    skipped = {r.id: r.detail for r in suite.results if r.status is Status.SKIP}
    assert set(skipped) == set(drive_profile(load_config("moteus")).not_applicable)
    assert all(d.startswith("not applicable: ") for d in skipped.values())
    if defect is None:
        assert not bad, [r.summary() for r in suite.results if r.id in bad]
        return
    assert EXPECTED[defect] | {"DRV-DEF-01"} <= bad
    assert bad - EXPECTED[defect] <= {"DRV-DEF-01", "MON-01"}


@pytest.mark.slow
def test_run_moteus_session_passes_the_report_audit(tmp_path: Path, vbus_dir: Path) -> None:
    log = tmp_path / "moteus.mcap"
    run = subprocess.run(
        [sys.executable, "-m", "exo_hil", "run", "--profile", "moteus", "--config", "moteus",
         "--bus", "moteus-run", "--interface", "exovcan", "--duration", "1.5",
         "--log", str(log), "--summary-json", str(tmp_path / "s.json")],
        capture_output=True, text=True, timeout=600, stdin=subprocess.DEVNULL,
        # the test is of the protocol, not of timing: a loaded machine may stall a while
        env={**os.environ, "EXOHIL_SESSION__STATUS_TIMEOUT_S": "5"},
    )  # fmt: skip
    assert run.returncode == 0, run.stdout + run.stderr
    summary = json.loads((tmp_path / "s.json").read_text())
    assert summary["limit_violations"] == 0 and summary["run_cycles"] == 600
    assert any("cannot report" in e for e in summary["events"])
    report = subprocess.run(
        [sys.executable, "-m", "exo_hil", "report", str(log), "--json", "--no-plots"],
        capture_output=True, text=True, timeout=300, stdin=subprocess.DEVNULL,
    )  # fmt: skip
    assert report.returncode == 0, report.stdout + report.stderr
    (audit,) = json.loads(report.stdout)["logs"]
    assert audit["verdict"] == "PASS" and audit["violations"] == 0
