"""Sessions with the virtual exoskeleton: a new master is accepted, an old one is not.

A real ``DriveMaster`` (key, session start, MACs) in front of the virtual exoskeleton
over the in-process loopback bus (issue #19 item 1 and issue #21 item 5).
"""

from __future__ import annotations

import logging
from collections.abc import Iterator

import can
import pytest

from exo_hil.can.codec import Codec
from exo_hil.can.messages import (
    ControlWord,
    DriveState,
    EStop,
    Param,
    ParamRequest,
    SessionRequest,
    SessionStatus,
    StopReason,
)
from exo_hil.errors import SessionRefusedError
from exo_hil.profiles.exo_master import DriveMaster
from exo_hil.runtime.exoskeleton_spec import exoskeleton_spec
from exo_hil.runtime.loopback import loopback_pair
from firmware_sim.exoskeleton import VirtualExoskeleton

from .conftest import make_config

KEY = bytes(range(32))
NODES = (1, 2, 3, 4, 5)


class Bench:
    def __init__(self, codec: Codec, key: bytes | None = KEY) -> None:
        self.codec = codec
        self.a, self.b = loopback_pair("sessions", fd=codec.is_fd)
        self.exo = VirtualExoskeleton(self.b, codec, exoskeleton_spec(make_config()), key=key)

    def master(self, key: bytes | None = KEY, codec: Codec | None = None) -> DriveMaster:
        return DriveMaster(self.a, codec or self.codec, NODES, service=self.exo.poll, key=key)

    def close(self) -> None:
        self.exo.close()
        self.a.shutdown()
        self.b.shutdown()


@pytest.fixture(params=["exo.dbc", "exo_classic.dbc"])
def bench(request: pytest.FixtureRequest) -> Iterator[Bench]:
    b = Bench(Codec.load(request.param))
    yield b
    b.close()


def _enable_and_back(m: DriveMaster) -> None:
    for word in (ControlWord.READY, ControlWord.ENABLE, ControlWord.DISABLE):
        m.send_torques([0.0] * 5, word, then_sync=True)
        m.collect_statuses(1.0)
        m.send_sync()
        m.collect_statuses(1.0)
    assert m.read_param(1, Param.TORQUE_LIMIT_NM) == 10.0


def test_a_second_and_third_master_are_accepted(bench: Bench) -> None:
    for _ in range(3):  # exo-hil run, run again, conformance after a run (#19 item 1)
        m = bench.master()
        m.wait_for_drives(5.0, 0.01)
        _enable_and_back(m)
    assert {d.state for d in bench.exo.drives} == {DriveState.DISABLED}


def test_a_stale_counter_within_a_session_is_still_rejected(bench: Bench) -> None:
    m = bench.master()
    m.wait_for_drives(5.0, 0.01)
    frame = m.param_frame(1, Param.TORQUE_LIMIT_NM)
    bench.a.send(frame)
    bench.exo.poll()
    m.poll(0.0)
    before = bench.exo.counters()[0].rejects
    bench.a.send(frame)  # again: its freshness was used
    bench.exo.poll()
    after = bench.exo.counters()[0].rejects
    assert sum(after.values()) == sum(before.values()) + 1
    assert after.get("freshness", 0) == before.get("freshness", 0) + 1


def test_a_master_with_another_key_is_refused() -> None:
    b = Bench(Codec.load("exo.dbc"))
    try:
        m = b.master(key=bytes(32))
        with pytest.raises(SessionRefusedError, match="its MAC did not verify"):
            m.wait_for_drives(5.0, 0.01)
        assert SessionRefusedError.exit_code == 10
    finally:
        b.close()


def test_a_master_of_another_dbc_is_refused(bench: Bench) -> None:
    text = bench.codec.dbc_text
    swapped = text.replace("Node1_Torque", "NodeX_Torque").replace("Node2_Torque", "Node1_Torque")
    swapped = swapped.replace("NodeX_Torque", "Node2_Torque")
    other = Codec.from_text(swapped, source="swapped.dbc")
    assert other.protocol_digest != bench.codec.protocol_digest
    m = bench.master(codec=other)
    with pytest.raises(SessionRefusedError, match="speaks another protocol"):
        m.wait_for_drives(5.0, 0.01)


def test_an_enabled_drive_refuses_a_new_session(bench: Bench) -> None:
    m = bench.master()
    m.wait_for_drives(5.0, 0.01)
    for word in (ControlWord.READY, ControlWord.ENABLE):
        m.send_torques([0.0] * 5, word, then_sync=True)
        m.collect_statuses(1.0)
    intruder = bench.master()
    with pytest.raises(SessionRefusedError, match="not disabled"):
        intruder.start_session(2.0, 0.01)
    m.send_torques([0.0] * 5, ControlWord.ENABLE, then_sync=True)  # the first master goes on
    assert {s.state for s in m.collect_statuses(1.0)} == {DriveState.ENABLED}


def test_a_replayed_session_start_is_refused() -> None:
    codec = Codec.load("exo.dbc")
    b = Bench(codec)
    sent: list[can.Message] = []

    class Tap(can.Listener):
        def on_message_received(self, msg: can.Message) -> None:
            if not msg.is_rx and 0x061 <= msg.arbitration_id <= 0x068:
                sent.append(
                    can.Message(
                        arbitration_id=msg.arbitration_id,
                        data=bytes(msg.data),
                        is_fd=True,
                        is_extended_id=False,
                        bitrate_switch=True,
                    )
                )

    try:
        m = DriveMaster(b.a, codec, NODES, service=b.exo.poll, key=KEY, listener=Tap())
        m.wait_for_drives(5.0, 0.01)
        m._outcomes.clear()
        for f in codec.encode(SessionRequest(0)):  # fresh challenges are out
            b.a.send(f)
        b.exo.poll()
        for f in sent:
            b.a.send(f)
        b.exo.poll()
        m.poll(0.0)
        assert {r.status for r in m._outcomes.values()} == {SessionStatus.REFUSED_AUTH}
        for f in sent:  # and once more: no challenge is outstanding any more
            b.a.send(f)
        b.exo.poll()
        m.poll(0.0)
        assert {r.status for r in m._outcomes.values()} == {SessionStatus.REFUSED_NO_CHALLENGE}
        _enable_and_back(m)  # the running session is untouched
    finally:
        b.close()


def test_an_estop_with_any_reason_is_honoured(bench: Bench) -> None:
    m = bench.master()
    m.wait_for_drives(5.0, 0.01)
    codec = bench.codec
    (frame,) = codec.encode(EStop(StopReason.TEST, 0))
    data = bytearray(frame.data)
    if codec.is_fd:
        data[3] = 0xEE  # reason 238: no VAL_ of the DBC
    else:
        data[1] = (data[1] & 0x0F) | 0xE0
    frame = can.Message(
        arbitration_id=0,
        data=data,
        is_fd=codec.is_fd,
        is_extended_id=False,
        bitrate_switch=codec.is_fd,
    )
    codec.reseal(frame)
    bench.a.send(frame)
    bench.exo.poll()
    assert {d.state for d in bench.exo.drives} == {DriveState.FAULT}


def test_a_reserved_bit_fails_closed(bench: Bench, caplog: pytest.LogCaptureFixture) -> None:
    m = bench.master()
    m.wait_for_drives(5.0, 0.01)
    codec = bench.codec
    frame = m.param_frame(1, Param.TORQUE_LIMIT_NM)
    frame.data[4] |= 0x02  # bit 33 (FD) / bit 33 of the Value on classic: FD reserved
    if not codec.is_fd:
        frame.data[1] |= 0x20  # classic: bits 13..15 reserved
        frame.data[4] &= ~0x02
    codec.reseal(frame)
    with caplog.at_level(logging.WARNING, logger="firmware_sim.exoskeleton"):
        bench.a.send(frame)
        bench.exo.poll()
        m.poll(0.0)
        bench.a.send(frame)
        bench.exo.poll()
    assert (1, Param.TORQUE_LIMIT_NM) not in m.param_responses
    assert bench.exo.counters()[0].rejects.get("reserved") == 2
    said = [r.getMessage() for r in caplog.records if "(reserved)" in r.getMessage()]
    assert len(said) == 1  # once at the default verbosity, then counted


def test_an_unauthenticated_write_before_the_session_is_refused() -> None:
    codec = Codec.load("exo.dbc")
    b = Bench(codec)
    try:
        for f in codec.encode(ParamRequest(1, Param.TORQUE_LIMIT_NM, True, 30.0, 0)):
            b.a.send(f)
        b.exo.poll()
        assert b.exo.drives[0].settings.torque_limit_nm == 10.0
        assert b.exo.counters()[0].rejects == {"no_session": 1}
    finally:
        b.close()
