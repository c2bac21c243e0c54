"""can-utils' ``candump -L`` records what python-can sends on vcan0."""

from __future__ import annotations

import itertools
from collections.abc import Callable

import can
import pytest
from socketcan_support import MARKER_ID, Candump, parse_candump_line

pytestmark = pytest.mark.socketcan

SENT = [
    can.Message(arbitration_id=0x123, is_extended_id=False, data=bytes.fromhex("DEADBEEF")),
    can.Message(arbitration_id=0x7FF, is_extended_id=False, data=b""),
    can.Message(arbitration_id=0x12345678, is_extended_id=True, data=bytes(range(8))),
    can.Message(arbitration_id=0x321, is_extended_id=False, is_remote_frame=True, dlc=2),
    can.Message(
        arbitration_id=0x100,
        is_extended_id=False,
        is_fd=True,
        bitrate_switch=True,
        data=bytes(range(64)),
    ),
    can.Message(arbitration_id=0x181, is_extended_id=False, is_fd=True, data=bytes(range(12))),
]


def key(msg: can.Message) -> tuple[object, ...]:
    data = b"" if msg.is_remote_frame else bytes(msg.data)
    return (
        msg.arbitration_id,
        msg.is_extended_id,
        msg.is_remote_frame,
        msg.is_fd,
        msg.bitrate_switch,
        data,
    )


def test_candump_records_python_can_frames(
    candump: Candump, open_socketcan: Callable[..., can.BusABC]
) -> None:
    tx = open_socketcan()
    for msg in SENT:
        tx.send(msg)
    lines = candump.stop(expect=len(SENT))

    frames = [parse_candump_line(line) for line in lines]
    assert [key(f) for f in frames] == [key(m) for m in SENT]
    assert {f.channel for f in frames} == {candump.channel}
    assert all(a.timestamp <= b.timestamp for a, b in itertools.pairwise(frames))
    # python-can's own reader of the format agrees, line for line.
    theirs = [m for m in can.CanutilsLogReader(str(candump.log)) if m.arbitration_id != MARKER_ID]
    assert [key(m) for m in theirs] == [key(m) for m in SENT]
