"""CiA 402 frames byte for byte, the power state machine's words, units, DBC, bus load."""

from __future__ import annotations

import math
from pathlib import Path

import cantools
import pytest
from hypothesis import given
from hypothesis import strategies as st

from exo_hil.can.errors import BusLoadError
from exo_hil.can.messages import ControlWord, DriveState, Param
from exo_hil.config import load_config
from exo_hil.profiles import cia402_frames as f
from exo_hil.profiles import drive_profile
from exo_hil.profiles.cia402 import Cia402LogCodec, cycle_bits, fitting_joints, fitting_rate_hz
from exo_hil.profiles.cia402_dbc import dbc_text
from exo_hil.profiles.cia402_od import PARAM_OBJECTS, Scaling, load_od

DBC = Path(__file__).parents[2] / "dbc" / "cia402.dbc"


def test_golden_bytes() -> None:
    assert f.rpdo1(3, 0x000F, -1234).arbitration_id == 0x203
    assert bytes(f.rpdo1(3, 0x000F, -1234).data) == bytes.fromhex("0f002efb")
    frame = f.tpdo1(2, 0x0237, -70000, 321)
    assert (frame.arbitration_id, bytes(frame.data)) == (0x182, bytes.fromhex("3702 90eefeff 4101"))
    assert bytes(f.tpdo2(2, 65536).data) == bytes.fromhex("00000100")
    assert f.tpdo2(2, 0).arbitration_id == 0x282
    assert bytes(f.nmt(f.NmtCommand.RESET_COMMUNICATION, 5).data) == b"\x82\x05"
    assert f.nmt(f.NmtCommand.START).arbitration_id == 0x000
    assert (f.sync().arbitration_id, bytes(f.sync().data)) == (0x080, b"")
    hb = f.heartbeat(1, f.NmtState.PRE_OPERATIONAL)
    assert (hb.arbitration_id, bytes(hb.data)) == (0x701, b"\x7f")
    assert bytes(f.sdo_upload_request(4, 0x6072, 0).data) == bytes.fromhex("4072600000000000")
    assert f.sdo_upload_request(4, 0x6072, 0).arbitration_id == 0x604
    assert bytes(f.sdo_download_request(4, 0x6060, 0, b"\x0a").data) == bytes.fromhex(
        "2f6060000a000000"
    )
    assert bytes(f.sdo_download_request(4, 0x1017, 0, b"\x64\x00").data) == bytes.fromhex(
        "2b17100064000000"
    )
    assert bytes(f.sdo_upload_response(4, 0x6072, 0, b"\x10\x27").data) == bytes.fromhex(
        "4b72600010270000"
    )
    assert bytes(f.sdo_abort(4, 0x6072, 0, 0x06090030).data) == bytes.fromhex("8072600030000906")
    assert f.sdo_abort(4, 0x6072, 0, 1).arbitration_id == 0x584
    assert bytes(f.emcy(1, 0x8130, 0x11, b"\x01\x01").data) == bytes.fromhex("3081110101000000")


def test_frames_parse_back() -> None:
    assert f.parse_rpdo1(bytes(f.rpdo1(1, 0x80, 32767).data)) == (0x80, 32767)
    assert f.parse_tpdo1(bytes(f.tpdo1(1, 0x0218, -5, -1).data)) == (0x0218, -5, -1)
    assert f.parse_tpdo2(bytes(f.tpdo2(1, -(1 << 31)).data)) == -(1 << 31)
    cmd, index, sub, payload = f.parse_sdo(
        bytes(f.sdo_upload_response(1, 0x607D, 2, b"\1\2\3").data)
    )
    assert (cmd, index, sub) == (0x47, 0x607D, 2)
    assert f.expedited_data(cmd, payload) == b"\1\2\3"
    assert f.expedited_data(0x41, b"\0\0\0\0") is None  # segmented


def test_expedited_download_refuses_what_it_cannot_carry() -> None:
    with pytest.raises(ValueError, match=r"1\.\.4 bytes"):
        f.sdo_download_request(1, 0x1008, 0, b"too long")


@pytest.mark.parametrize("state", list(DriveState))
def test_statusword_reports_every_state(state: DriveState) -> None:
    assert f.state_of(f.statusword_of(state)) is state
    if state is DriveState.READY:
        assert f.state_of(f.statusword_of(state, switched_on=True)) is DriveState.READY
    if state is DriveState.FAULT:
        assert f.statusword_of(state, ramping=True) & 0x4F == 0x0F  # fault reaction active
        assert f.state_of(f.statusword_of(state, ramping=True)) is DriveState.FAULT


@pytest.mark.parametrize("command", list(ControlWord))
def test_controlword_carries_every_command(command: ControlWord) -> None:
    assert f.command_of(f.CONTROLWORD[command], previous=0) is command


def test_fault_reset_only_on_the_rising_edge() -> None:
    assert f.command_of(0x80, previous=0x00) is ControlWord.FAULT_RESET
    assert f.command_of(0x80, previous=0x80) is not ControlWord.FAULT_RESET
    assert f.command_of(0x07) is ControlWord.READY  # switch on
    assert f.command_of(0x0B) is ControlWord.QUICK_STOP  # quick stop bit low


@given(st.integers(0, 0xFFFF))
def test_every_statusword_decodes_to_a_state(sw: int) -> None:
    assert f.state_of(sw) in set(DriveState)


@given(
    st.sampled_from([Param.TORQUE_LIMIT_NM, Param.RATE_LIMIT_NM_S, Param.WATCHDOG_TIMEOUT_S,
                     Param.POSITION_MAX_RAD, Param.VELOCITY_LIMIT_RAD_S,
                     Param.HEARTBEAT_PERIOD_S]),
    st.floats(0.0, 30.0),
    st.integers(100, 5000),
    st.integers(1 << 10, 1 << 20),
)  # fmt: skip
def test_limits_round_to_the_tighter_side(
    param: Param, value: float, rated: int, increments: int
) -> None:
    s = Scaling(rated, increments)
    raw = s.to_raw(param, value)
    assert s.to_si(param, raw) <= value + 1e-9
    assert s.to_raw(param, s.to_si(param, raw)) == raw  # on the grid: stays there


@given(st.floats(-30.0, 30.0), st.integers(1 << 10, 1 << 20))
def test_window_lower_end_rounds_up(value: float, increments: int) -> None:
    s = Scaling(1000, increments)
    raw = s.to_raw(Param.POSITION_MIN_RAD, value)
    assert s.to_si(Param.POSITION_MIN_RAD, raw) >= value - 1e-9


def test_every_parameter_object_is_in_the_eds() -> None:
    od = load_od(1)
    for param, (index, sub) in PARAM_OBJECTS.items():
        obj = od[index]
        var = obj[sub] if hasattr(obj, "subindices") else obj
        assert var.default is not None, param
    assert od[0x1000].default == 0x00020192  # CiA 402 servo drive
    assert od[0x1400][1].default == 0x201  # $NODEID resolved


def test_shipped_dbc_is_the_generated_one() -> None:
    assert DBC.read_text(encoding="utf-8") == dbc_text()


def test_cantools_decodes_the_pdos_in_si_units() -> None:
    db = cantools.database.load_file(str(DBC))
    rpdo = db.decode_message(0x203, bytes(f.rpdo1(3, 0x0F, -1234).data))
    assert rpdo == {"Controlword": 0x0F, "TargetTorque": pytest.approx(-1.234)}
    tpdo = db.decode_message(0x182, bytes(f.tpdo1(2, 0x0237, 131072, 500).data))
    assert tpdo["PositionActualValue"] == pytest.approx(2 * math.pi)
    assert tpdo["TorqueActualValue"] == pytest.approx(0.5)
    assert db.decode_message(0x282, bytes(f.tpdo2(2, -65536).data))[
        "VelocityActualValue"
    ] == pytest.approx(-math.pi)


def test_log_codec_reads_commands_and_statuses() -> None:
    codec = Cia402LogCodec(Scaling())
    cmd = codec.decode(f.rpdo1(4, 0x0F, 20))
    sp = cmd.setpoints[0]  # type: ignore[union-attr]
    assert (sp.node, sp.torque_nm, sp.control) == (4, pytest.approx(0.02), ControlWord.ENABLE)
    status = codec.decode(f.tpdo1(4, 0x0218, 0, -7))
    assert status.state is DriveState.FAULT and status.torque_nm == pytest.approx(-0.007)  # type: ignore[union-attr]


def test_bus_load_of_the_paper_schedule_does_not_fit() -> None:
    cfg = load_config("example3", overrides={"drives.profile": "cia402"})
    profile = drive_profile(cfg)
    assert cycle_bits(5) == 55 + 5 * (95 + 135 + 95)  # SYNC, RPDO1, TPDO1, TPDO2
    with pytest.raises(BusLoadError) as err:
        profile.check()
    text = str(err.value)
    assert "168.4 %" in text and "5 joints at 1000 Hz" in text
    assert "5 joints at ≤ 414 Hz" in text and "≤ 1 joints at 1000 Hz" in text
    assert err.value.exit_code == 3


def test_shipped_cia402_config_fits() -> None:
    cfg = load_config("cia402")
    load = drive_profile(cfg).check()
    assert load.total == pytest.approx(0.676, abs=0.001)
    assert load.within_budget
    rate = fitting_rate_hz(5, 1e6, 0.7, 10.0)
    assert 400 < rate < 420 and fitting_joints(400, 1e6, 0.7, 10.0) == 5


def test_busload_command_says_what_fits() -> None:
    from click.testing import CliRunner

    from exo_hil.cli.main import cli

    over = CliRunner().invoke(cli, ["busload", "--profile", "cia402"])
    assert over.exit_code == 3
    assert "total 168.4 % of the bus, budget 70.0 %: OVER budget" in over.output
    assert "what fits: 5 joints at ≤ 414 Hz, or ≤ 1 joints at 1000 Hz" in over.output
    fits = CliRunner().invoke(cli, ["busload", "--config", "cia402"])
    assert fits.exit_code == 0, fits.output
    assert "RPDO1 controlword+torque 5" in fits.output and "67.6 %" in fits.output


@pytest.mark.parametrize("profile", ["cia402", "moteus"])
def test_inprocess_session_and_its_audit(profile: str, tmp_path: Path) -> None:
    from exo_hil.report.analysis import analyze
    from exo_hil.report.logfile import read_log
    from exo_hil.runtime.runner import RunOptions, run_session

    cfg = load_config(profile, overrides={"timing.duration_s": 0.25}, environ={})
    log = tmp_path / f"{profile}.mcap"
    result = run_session(cfg, RunOptions(log_path=log, sim="inprocess"))
    assert result.exit_code == 0, result.reason
    assert result.run_cycles == 100 and result.limit_violations == 0
    analysis = analyze(read_log(log))
    assert analysis.verdict == "PASS" and analysis.violations == 0
    assert analysis.commands >= 5 * 100  # one command frame per joint and cycle
    assert analysis.statuses >= 5 * 100
    # the report's read keeps a profile's frames (audited one by one): the same audit
    from exo_hil.report.analysis import read_for_report

    reported = analyze(read_for_report(log), keep_frames=False)
    assert [repr(vars(j)) for j in reported.audit] == [repr(vars(j)) for j in analysis.audit]
    assert (reported.commands, reported.statuses) == (analysis.commands, analysis.statuses)
