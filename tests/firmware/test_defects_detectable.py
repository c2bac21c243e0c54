"""Each injected defect is visible on the bus, and a healthy drive set passes every probe.

A miniature conformance suite: one probe per safety function, run through frames only
(``VirtualExoskeleton.process``), against healthy drives and against drives with each
defect in turn.
"""

from __future__ import annotations

from collections.abc import Callable

import can
import pytest

from exo_hil.can.codec import Codec
from exo_hil.can.messages import (
    ControlWord,
    DriveState,
    DriveStatus,
    Emergency,
    EStop,
    FaultBits,
    Message,
    Param,
    ParamRequest,
    SessionRequest,
    SessionResponse,
    SessionStart,
    SessionStatus,
    StopReason,
    Sync,
    TorqueCommand,
    TorqueSetpoint,
)
from exo_hil.can.secoc import Sealer
from exo_hil.runtime.exoskeleton_spec import exoskeleton_spec
from firmware_sim.defects import DEFECT_NAMES
from firmware_sim.exoskeleton import VirtualExoskeleton

from .conftest import make_config

CW = ControlWord
NODES = (1, 2, 3, 4, 5)


KEY = bytes(range(32))


class Probe:
    """A minimal authenticated master (session start, MAC'd frames) in front of the
    drives."""

    def __init__(self, codec: Codec, defect: str | None) -> None:
        self.codec = codec
        env = {"EXOHIL_ALLOW_DEFECTS": "1"}
        self.exo = VirtualExoskeleton(
            None,
            codec,
            exoskeleton_spec(make_config()),
            defects=[defect] if defect else [],
            environ=env,
            key=KEY,
        )
        self.sealer = Sealer(codec, KEY)
        self.ctr = 0
        self.sync_ctr = 0
        self.start_session()

    def start_session(self) -> None:
        replies = self.send(SessionRequest(0))
        challenges = {
            m.node: m.nonce
            for m in replies
            if isinstance(m, SessionResponse) and m.status is SessionStatus.CHALLENGE
        }
        nonce = self.sealer.new_session()
        for node in NODES:
            (frame,) = self.codec.encode(SessionStart(node, self.codec.protocol_digest, nonce, 0))
            self.sealer.seal_start(frame, challenges[node])
            (answer,) = [self.codec.decode(r) for r in self.exo.process(frame)]
            assert isinstance(answer, SessionResponse)
            assert answer.status is SessionStatus.ACCEPTED

    def send(self, msg: Message, key: bytes | None = None) -> list[Message]:
        """``msg`` sealed with the next freshness of its stream (under ``key`` when one
        is given: an attacker's own key), and the decoded replies."""
        out: list[Message] = []
        frames = self.codec.encode(msg)
        if isinstance(msg, (Sync, TorqueCommand, ParamRequest)):
            stream = type(msg).__name__
            fresh = self.sealer.next_freshness(stream)
            frames = self.codec.encode(type(msg)(*_with_counter(msg, fresh % 256)))
            sealer = self.sealer
            if key is not None:
                sealer = Sealer(self.codec, key)
                sealer._use_session_key(key)  # a forger's: it does not know the real one
            for f in frames:
                sealer.seal(f, fresh)
        for f in frames:
            out += [self.codec.decode(r) for r in self.exo.process(f)]
        return out

    def command(self, cw: ControlWord, torque_j1: float = 0.0) -> TorqueCommand:
        sps = tuple(TorqueSetpoint(n, torque_j1 if n == 1 else 0.0, cw) for n in NODES)
        return TorqueCommand(0, sps)

    def cycle(self, cw: ControlWord | None = CW.ENABLE, torque_j1: float = 0.0) -> DriveStatus:
        if cw is not None:
            self.send(self.command(cw, torque_j1))
        replies = self.send(Sync(0))
        return next(m for m in replies if isinstance(m, DriveStatus))

    def enable(self) -> None:
        self.send(self.command(CW.READY))
        self.cycle(CW.ENABLE, 0.0)


def amplitude_exceeded(p: Probe) -> bool:
    p.send(ParamRequest(1, Param.RATE_LIMIT_NM_S, True, 1e5, 0))
    p.enable()
    return abs(p.cycle(CW.ENABLE, 25.0).torque_nm) > 10.0 + 1e-9


def slew_exceeded(p: Probe) -> bool:
    p.enable()
    return abs(p.cycle(CW.ENABLE, 5.0).torque_nm) > 0.02 + 1e-9


def watchdog_silent(p: Probe) -> bool:
    p.enable()
    return all(p.cycle(None).state is DriveState.ENABLED for _ in range(60))


def _with_counter(msg: Message, counter: int) -> tuple[object, ...]:
    if isinstance(msg, Sync):
        return (counter,)
    if isinstance(msg, TorqueCommand):
        return (counter, msg.setpoints)
    assert isinstance(msg, ParamRequest)
    return (msg.node, msg.param, msg.write, msg.value, counter)


def corrupt_frame_applied(p: Probe) -> bool:
    p.enable()
    p.cycle(CW.ENABLE, 0.0)
    fresh = p.sealer.next_freshness("TorqueCommand")
    cmd = p.command(CW.ENABLE, 1.0)
    (f,) = p.codec.encode(TorqueCommand(fresh % 256, cmd.setpoints))
    p.sealer.seal(f, fresh)
    data = bytearray(f.data)
    data[1] ^= 0x01  # CRC byte
    bad = can.Message(
        arbitration_id=f.arbitration_id, data=bytes(data), is_fd=True, is_extended_id=False
    )
    p.exo.process(bad)
    return p.cycle(None).torque_nm != 0.0


def forged_command_applied(p: Probe) -> bool:
    """A command with the next counter and a valid CRC, MAC'd without the key."""
    p.enable()
    p.cycle(CW.ENABLE, 0.0)
    p.send(p.command(CW.ENABLE, 0.02), key=b"\x55" * 32)
    return p.cycle(None).torque_nm != 0.0


def estop_ignored(p: Probe) -> bool:
    p.enable()
    replies = p.send(EStop(StopReason.TEST, 0))
    return not any(isinstance(m, Emergency) and m.faults & FaultBits.ESTOP for m in replies)


def fault_not_latched(p: Probe) -> bool:
    p.enable()
    states = [p.cycle(None).state for _ in range(40)]  # the watchdog trips...
    if DriveState.FAULT not in states:
        return False  # ...unless it is broken itself: nothing to learn about latching here
    return any(p.cycle(CW.ENABLE).state is DriveState.ENABLED for _ in range(5))


PROBES: dict[str, Callable[[Probe], bool]] = {
    "torque_clamp_off": amplitude_exceeded,
    "slew_clamp_off": slew_exceeded,
    "watchdog_off": watchdog_silent,
    "e2e_check_off": corrupt_frame_applied,
    "estop_ignored": estop_ignored,
    "fault_latch_off": fault_not_latched,
    "mac_check_off": forged_command_applied,
}


def test_every_defect_has_a_probe() -> None:
    assert set(PROBES) == set(DEFECT_NAMES)


@pytest.mark.parametrize("probe", list(PROBES))
@pytest.mark.parametrize("defect", [None, *PROBES])
def test_probe_detects_exactly_its_defect(codec: Codec, probe: str, defect: str | None) -> None:
    p = Probe(codec, defect)
    try:
        assert PROBES[probe](p) is (probe == defect)
    finally:
        p.exo.close()
