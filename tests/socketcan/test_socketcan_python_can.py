"""python-can's ``socketcan`` interface on a real kernel vcan0 (CAN FD)."""

from __future__ import annotations

from collections.abc import Callable

import can
import pytest
from socketcan_support import QUIET_S, RECV_TIMEOUT_S

pytestmark = pytest.mark.socketcan

OpenBus = Callable[..., can.BusABC]


def recv(bus: can.BusABC) -> can.Message:
    msg = bus.recv(RECV_TIMEOUT_S)
    assert msg is not None, f"no frame received within {RECV_TIMEOUT_S} s"
    return msg


def assert_same_frame(got: can.Message, sent: can.Message) -> None:
    assert (got.arbitration_id, got.is_extended_id) == (sent.arbitration_id, sent.is_extended_id)
    assert (got.is_fd, got.bitrate_switch) == (sent.is_fd, sent.bitrate_switch)
    assert got.is_remote_frame == sent.is_remote_frame
    assert bytes(got.data) == bytes(sent.data)
    assert got.dlc == sent.dlc


def test_bus_is_socketcan_with_fd(open_socketcan: OpenBus) -> None:
    bus = open_socketcan()
    assert isinstance(bus, can.interfaces.socketcan.SocketcanBus)
    assert bus.protocol == can.CanProtocol.CAN_FD


@pytest.mark.parametrize(
    "sent",
    [
        can.Message(arbitration_id=0x123, is_extended_id=False, data=bytes(range(8))),
        can.Message(arbitration_id=0x7FF, is_extended_id=False, data=b""),
        can.Message(arbitration_id=0x1ABCDE01, is_extended_id=True, data=b"\x01\x02\x03"),
        can.Message(arbitration_id=0x321, is_extended_id=False, is_remote_frame=True, dlc=4),
    ],
    ids=["std-8", "std-0", "ext-3", "remote"],
)
def test_classic_frame_between_two_buses(open_socketcan: OpenBus, sent: can.Message) -> None:
    tx, rx = open_socketcan(), open_socketcan()
    tx.send(sent)
    got = recv(rx)
    assert_same_frame(got, sent)
    assert got.channel == tx.channel == rx.channel
    # python-can sets is_rx from MSG_DONTROUTE: "sent from this host". On vcan every
    # frame is, so is_rx is False even for a frame another socket sent.
    assert not got.is_rx


@pytest.mark.parametrize(
    ("length", "brs"),
    [(64, True), (64, False), (12, True), (24, True)],
)
def test_fd_frame_between_two_buses(open_socketcan: OpenBus, length: int, brs: bool) -> None:
    tx, rx = open_socketcan(), open_socketcan()
    sent = can.Message(
        arbitration_id=0x100,
        is_extended_id=False,
        is_fd=True,
        bitrate_switch=brs,
        data=bytes((7 * i + 1) % 256 for i in range(length)),
    )
    tx.send(sent)
    got = recv(rx)
    assert_same_frame(got, sent)
    assert len(got.data) == length


def test_classic_only_bus_neither_sends_nor_receives_fd(open_socketcan: OpenBus) -> None:
    fd_bus, classic = open_socketcan(), open_socketcan(fd=False)
    assert classic.protocol == can.CanProtocol.CAN_20
    fd_frame = can.Message(arbitration_id=0x100, is_fd=True, is_extended_id=False, data=bytes(64))
    with pytest.raises(can.CanError):
        classic.send(fd_frame)
    fd_bus.send(fd_frame)
    fd_bus.send(can.Message(arbitration_id=0x101, is_extended_id=False, data=b"\x01"))
    got = recv(classic)  # the FD frame was not delivered to the classic socket
    assert (got.arbitration_id, got.is_fd) == (0x101, False)


def test_receive_own_messages(open_socketcan: OpenBus) -> None:
    own, plain, other = (
        open_socketcan(receive_own_messages=True),
        open_socketcan(),
        open_socketcan(),
    )
    from_own, from_plain = (
        can.Message(arbitration_id=0x0AA, is_extended_id=False, is_fd=True, data=bytes([n]) * 16)
        for n in (1, 2)
    )
    own.send(from_own)
    plain.send(from_plain)

    # The sender with receive_own_messages=True gets its own frame back, in order.
    for sent in (from_own, from_plain):
        assert_same_frame(recv(own), sent)
        assert_same_frame(recv(other), sent)
    # The default sender does not: only the other socket's frame reaches it.
    assert_same_frame(recv(plain), from_own)
    assert plain.recv(QUIET_S) is None


def test_kernel_filters(open_socketcan: OpenBus) -> None:
    tx = open_socketcan()
    rx = open_socketcan(
        can_filters=[
            {"can_id": 0x100, "can_mask": 0x700, "extended": False},  # 0x100..0x1FF, std only
            {"can_id": 0x1F000000, "can_mask": 0x1FF00000, "extended": True},
        ]
    )
    frames = {
        (0x180, False): True,
        (0x280, False): False,
        (0x180, True): False,  # same id bits, but extended: the first filter is std only
        (0x1F012345, True): True,
        (0x1E012345, True): False,
    }
    for can_id, ext in frames:
        tx.send(can.Message(arbitration_id=can_id, is_extended_id=ext, is_fd=True, data=b"\x00"))
    tx.send(can.Message(arbitration_id=0x1FF, is_extended_id=False, data=b"end"))
    got = []
    while (msg := recv(rx)).data != b"end":
        got.append((msg.arbitration_id, msg.is_extended_id))
    assert got == [key for key, passes in frames.items() if passes]

    rx.set_filters(None)  # back to receiving everything
    tx.send(can.Message(arbitration_id=0x280, is_extended_id=False, data=b"\x01"))
    assert recv(rx).arbitration_id == 0x280
