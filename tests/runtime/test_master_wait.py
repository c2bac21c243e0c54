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
