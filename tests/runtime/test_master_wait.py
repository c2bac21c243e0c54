"""Ctrl-C while the master waits for drives that do not answer ends the wait at once."""

from __future__ import annotations

import threading
import time

import can
import pytest

from exo_hil.can.codec import Codec
from exo_hil.errors import SessionInterrupted
from exo_hil.profiles.exo_master import DriveMaster


def test_an_interrupt_ends_the_wait_for_drives() -> None:
    bus = can.Bus(interface="virtual", channel="nobody-here", protocol=can.CanProtocol.CAN_FD)
    try:
        master = DriveMaster(bus, Codec.load("exo.dbc"), [1, 2, 3])
        timer = threading.Timer(0.2, setattr, (master, "interrupted", True))
        timer.start()
        start = time.monotonic()
        with pytest.raises(SessionInterrupted, match="waiting for the drives"):
            master.wait_for_drives(timeout_s=5.0, sync_period_s=0.01)
        assert time.monotonic() - start < 1.0  # not the 5 s heartbeat timeout
        timer.join()
    finally:
        bus.shutdown()


def test_statuses_that_came_while_the_master_was_held_up_are_read_before_a_timeout() -> None:
    """The master polls, finds nothing, and is held up past its deadline while every
    drive's status arrives: it reads the bus once more before it judges, and the
    statuses that waited count (judged on what it had read, it stopped a session on a
    timeout of drives that had answered in time)."""
    from exo_hil.can.messages import DriveState, DriveStatus, FaultBits

    codec = Codec.load("exo.dbc")
    nodes = [1, 2, 3]
    buses = [
        can.Bus(interface="virtual", channel="held-master", protocol=can.CanProtocol.CAN_FD)
        for _ in range(2)
    ]
    try:
        master = DriveMaster(buses[0], codec, nodes)
        poll = master.poll
        held = [True]
        polls = [0]

        def held_up_once(timeout_s: float = 0.0) -> object:
            got = poll(timeout_s)
            polls[0] += 1
            if held[0] and polls[0] == 2:  # inside the wait, its deadline set
                held[0] = False
                for node in nodes:  # the drives answer while this process is not running
                    status = DriveStatus(
                        node, 0.0, 0.0, 0.0, DriveState.ENABLED, FaultBits(0), 0, 0
                    )
                    for frame in codec.encode(status):
                        buses[1].send(frame)
                time.sleep(0.030)  # past the deadline
            return got

        master.poll = held_up_once  # type: ignore[method-assign]
        statuses = master.collect_statuses(0.010)
        assert not held[0]
        assert sorted(s.node for s in statuses) == nodes
    finally:
        for bus in buses:
            bus.shutdown()
