"""The virtual CiA 402 drives frame by frame (no bus): NMT, SDO, PDOs, the state machine,
the watchdogs, EMCY and the defect switches."""

from __future__ import annotations

from collections.abc import Iterable

import can
import pytest

from exo_hil.config import load_config
from exo_hil.profiles import cia402_frames as f
from exo_hil.runtime.exoskeleton_spec import exoskeleton_spec
from firmware_sim.profiles.cia402 import Cia402Exoskeleton

NODES = (1, 2, 3, 4, 5)


class Rig:
    """Feeds frames to the virtual drives, keeps what they answer."""

    def __init__(self, defects: Iterable[str] = (), monkeypatch: pytest.MonkeyPatch | None = None):
        cfg = load_config("cia402", overrides={"timing.duration_s": 1.0})
        env = {"EXOHIL_ALLOW_DEFECTS": "1"} if defects else {}
        self.exo = Cia402Exoskeleton(None, exoskeleton_spec(cfg), defects=defects, environ=env)
        self.out: list[can.Message] = []

    def send(self, *frames: can.Message) -> list[can.Message]:
        got: list[can.Message] = []
        for frame in frames:
            got += self.exo.process(frame)
        self.out += got
        return got

    def sdo(self, frame: can.Message) -> tuple[int, int, int, bytes]:
        (answer,) = self.send(frame)
        assert answer.arbitration_id == f.SDO_TX_BASE + (frame.arbitration_id & 0x7F)
        return f.parse_sdo(bytes(answer.data))

    def cycle(self, cw: int, torque: int = 0, *, heartbeat: bool = True) -> dict[int, tuple]:
        frames = [f.rpdo1(n, cw, torque) for n in NODES] + [f.sync()]
        if heartbeat:
            frames.append(f.heartbeat(f.MASTER_NODE_ID, f.NmtState.OPERATIONAL))
        got = self.send(*frames)
        return {
            m.arbitration_id - f.TPDO1_BASE: f.parse_tpdo1(bytes(m.data))
            for m in got
            if m.arbitration_id & 0x780 == f.TPDO1_BASE
        }

    def start(self) -> None:
        self.send(f.nmt(f.NmtCommand.START))

    def enable(self) -> dict[int, tuple]:
        self.start()
        self.cycle(f.CW_SHUTDOWN)
        self.cycle(f.CW_SWITCH_ON)
        return self.cycle(f.CW_ENABLE_OPERATION)


def _abort(answer: tuple[int, int, int, bytes]) -> int:
    cmd, _, _, payload = answer
    assert cmd == 0x80
    return int.from_bytes(payload, "little")


def test_boot_up_and_nmt_states() -> None:
    rig = Rig()
    got = rig.send(f.nmt(f.NmtCommand.RESET_COMMUNICATION, 2))
    assert [(m.arbitration_id, bytes(m.data)) for m in got] == [(0x702, b"\x00")]
    assert rig.send(f.sync()) == []  # pre-operational: no PDOs
    rig.send(f.nmt(f.NmtCommand.START, 2))
    ids = sorted(m.arbitration_id for m in rig.send(f.sync()))
    assert ids == [0x182, 0x282]  # only node 2 is operational
    rig.start()
    assert len(rig.send(f.sync())) == 2 * len(NODES)


def test_rpdo_ignored_unless_operational() -> None:
    rig = Rig()
    rig.send(f.rpdo1(1, f.CW_SHUTDOWN, 0))
    rig.start()
    status = rig.cycle(f.CW_DISABLE_VOLTAGE)
    assert status[1][0] == f.SW_SWITCH_ON_DISABLED


def test_power_state_machine() -> None:
    rig = Rig()
    rig.start()
    assert rig.cycle(f.CW_SHUTDOWN)[1][0] == f.SW_READY_TO_SWITCH_ON
    assert rig.cycle(f.CW_SWITCH_ON)[1][0] == f.SW_SWITCHED_ON
    assert rig.cycle(f.CW_ENABLE_OPERATION)[1][0] == f.SW_OPERATION_ENABLED
    assert rig.cycle(f.CW_QUICK_STOP)[1][0] == f.SW_QUICK_STOP_ACTIVE
    assert rig.cycle(f.CW_DISABLE_VOLTAGE)[1][0] == f.SW_SWITCH_ON_DISABLED


def test_torque_is_clamped_to_the_max_torque_object() -> None:
    rig = Rig()
    answer = rig.sdo(f.sdo_download_request(1, 0x6072, 0, (100).to_bytes(2, "little")))
    assert answer[0] == 0x60  # written while disabled: 0.1 N·m
    rig.enable()
    torques = [rig.cycle(f.CW_ENABLE_OPERATION, 1000)[1][2] for _ in range(20)]
    assert max(torques) == 100  # per mille of 1 N·m rated
    other = rig.cycle(f.CW_ENABLE_OPERATION, 1000)[2][2]
    assert other == 1000  # node 2 keeps its 10 N·m limit (its slew reached 1 N·m)


def test_slew_is_limited_by_the_torque_slope() -> None:
    rig = Rig()
    rig.enable()
    torques = [rig.cycle(f.CW_ENABLE_OPERATION, 1000)[1][2] for _ in range(5)]
    steps = [b - a for a, b in zip([0, *torques], torques, strict=False)]
    assert max(steps) == 50  # 20 N·m/s × 2.5 ms = 0.05 N·m


def test_sdo_refusals() -> None:
    rig = Rig()
    assert _abort(rig.sdo(f.sdo_upload_request(1, 0x6FFF, 0))) == f.SdoAbort.OBJECT_MISSING
    assert _abort(rig.sdo(f.sdo_upload_request(1, 0x607D, 7))) == f.SdoAbort.SUBINDEX_MISSING
    ro = f.sdo_download_request(1, 0x6041, 0, b"\0\0")
    assert _abort(rig.sdo(ro)) == f.SdoAbort.WRITE_READ_ONLY
    big = f.sdo_download_request(1, 0x6072, 0, (40000).to_bytes(2, "little"))
    assert _abort(rig.sdo(big)) == f.SdoAbort.VALUE_RANGE
    wrong = f.sdo_download_request(1, 0x6072, 0, b"\1\0\0\0")
    assert _abort(rig.sdo(wrong)) == f.SdoAbort.LENGTH_MISMATCH
    mode = f.sdo_download_request(1, 0x6060, 0, b"\x08")  # cyclic sync. position: not here
    assert _abort(rig.sdo(mode)) == f.SdoAbort.VALUE_RANGE
    remap = f.sdo_download_request(1, 0x1A00, 1, (0x60410010 + 1).to_bytes(4, "little"))
    assert _abort(rig.sdo(remap)) == f.SdoAbort.VALUE_RANGE
    rig.enable()
    late = f.sdo_download_request(1, 0x6072, 0, (100).to_bytes(2, "little"))
    assert _abort(rig.sdo(late)) == f.SdoAbort.DEVICE_STATE  # limits only while disabled


def test_limits_objects_read_back_the_config() -> None:
    rig = Rig()
    values = {}
    for key in [(0x6072, 0), (0x6087, 0), (0x6076, 0), (0x607D, 1), (0x607D, 2), (0x6080, 0),
                (0x1017, 0), (0x1016, 1), (0x1400, 5), (0x605E, 0), (0x2000, 0)]:  # fmt: skip
        cmd, _, _, payload = rig.sdo(f.sdo_upload_request(3, *key))
        data = f.expedited_data(cmd, payload)
        assert data is not None and cmd >> 5 == 2
        values[key] = int.from_bytes(data, "little", signed=key == (0x607D, 1))
    assert values == {
        (0x6072, 0): 10000,  # 10 N·m in per mille of 1 N·m
        (0x6087, 0): 20000,  # 20 N·m/s
        (0x6076, 0): 1000,
        (0x607D, 1): -31291,  # ceil(-1.5 rad × 131072 / 2π)
        (0x607D, 2): 52151,  # floor(2.5 rad × 131072 / 2π)
        (0x6080, 0): 57,  # floor(6 rad/s in rpm)
        (0x1017, 0): 100,
        (0x1016, 1): 0x007F012C,  # the master (0x7F) within 300 ms
        (0x1400, 5): 20,  # the RPDO deadline: the 20 ms command watchdog
        (0x605E, 0): 1,  # SS1
        (0x2000, 0): 0,
    }


def _emcy(frames: list[can.Message]) -> list[tuple[int, int, int, bytes]]:
    return [
        (m.arbitration_id - f.EMCY_BASE, *f.parse_emcy(bytes(m.data)))
        for m in frames
        if 0x080 < m.arbitration_id <= 0x0FF
    ]


@pytest.mark.parametrize("defects", [(), ("watchdog_off",)])
def test_master_heartbeat_lost_faults_an_enabled_drive(defects: tuple[str, ...]) -> None:
    rig = Rig(defects)
    rig.enable()
    rig.out.clear()
    # RPDOs keep coming, so the command watchdog is fed: only the consumer can trip
    states = [rig.cycle(f.CW_ENABLE_OPERATION, heartbeat=False)[1][0] for _ in range(130)]
    if defects:
        assert states[-1] == f.SW_OPERATION_ENABLED
        assert _emcy(rig.out) == []
    else:
        assert states[-1] & 0x4F in (0x08, 0x0F)  # fault (reaction)
        assert states.index(states[-1]) == 120  # 300 ms at 2.5 ms per SYNC
        codes = {(node, code) for node, code, _, _ in _emcy(rig.out)}
        assert codes == {(n, 0x8130) for n in NODES}


def test_command_watchdog_is_the_rpdo_deadline() -> None:
    rig = Rig()
    rig.enable()
    rig.out.clear()
    for _ in range(10):  # SYNCs and heartbeats, no RPDO: 25 ms > 20 ms
        rig.send(f.sync(), f.heartbeat(f.MASTER_NODE_ID, f.NmtState.OPERATIONAL))
    emcys = _emcy(rig.out)
    assert {node for node, *_ in emcys} == set(NODES)
    assert all(vendor[0] == 0x01 for *_, vendor in emcys)  # FaultBits.WATCHDOG


@pytest.mark.parametrize("defects", [(), ("estop_ignored",)])
def test_nmt_stop_is_the_abort_connection_fault(defects: tuple[str, ...]) -> None:
    rig = Rig(defects)
    rig.enable()
    rig.out.clear()
    rig.send(f.nmt(f.NmtCommand.STOP))
    rig.send(f.nmt(f.NmtCommand.START))
    state = rig.cycle(f.CW_ENABLE_OPERATION)[1][0]
    if defects:
        assert state == f.SW_OPERATION_ENABLED
    else:
        assert state & 0x4F in (0x08, 0x0F)
        assert {code for _, code, _, _ in _emcy(rig.out)} == {0x8140}


def test_fault_latches_until_a_fault_reset() -> None:
    rig = Rig()
    rig.enable()
    rig.send(f.nmt(f.NmtCommand.STOP))
    rig.start()
    for _ in range(3):
        rig.cycle(f.CW_DISABLE_VOLTAGE)  # the SS1 ramp ends at zero torque
    assert rig.cycle(f.CW_DISABLE_VOLTAGE)[1][0] & 0x4F in (0x08, 0x0F)  # latched
    assert rig.cycle(f.CW_FAULT_RESET)[1][0] == f.SW_SWITCH_ON_DISABLED


def test_short_rpdo_is_rejected_and_counted() -> None:
    rig = Rig()
    rig.start()
    bad = can.Message(arbitration_id=0x201, data=b"\x06\x00\x00", is_extended_id=False)
    rig.send(bad)
    assert rig.exo.drives[0].rejects == {"dlc": 1}
    cmd, _, _, payload = rig.sdo(f.sdo_upload_request(1, 0x2002, 0))
    assert f.expedited_data(cmd, payload) == (1).to_bytes(4, "little")


def test_realtime_a_master_heartbeat_read_late_counts_from_its_arrival() -> None:
    """Realtime on the real clock: the drives' process is held up 40 ms after the
    master's heartbeat came; the heartbeat consumer counts it from its arrival, as it
    does the SYNCs it is checked at (counted from its reading, it was 40 ms fresher
    than it was, and a lost master tripped that much later)."""
    import time

    cfg = load_config("cia402", overrides={"timing.duration_s": 1.0})
    buses = [can.Bus(interface="virtual", channel="cia402-hb-late") for _ in range(2)]
    try:
        exo = Cia402Exoskeleton(buses[1], exoskeleton_spec(cfg), clock="realtime")
        try:
            buses[0].send(f.heartbeat(f.MASTER_NODE_ID, f.NmtState.OPERATIONAL))
            sent = time.monotonic() - exo._wall0
            time.sleep(0.040)  # the drives' process is held up
            exo.poll(0.0)
            seen = {cn.master_heartbeat_s for cn in exo.nodes.values()}
            assert len(seen) == 1
            (at,) = seen
            assert at is not None and abs(at - sent) < 0.010, (at, sent)
        finally:
            exo.close()
    finally:
        for bus in buses:
            bus.shutdown()
