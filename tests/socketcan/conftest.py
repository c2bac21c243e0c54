"""Fixtures of the SocketCAN tests: detection of a usable vcan0, buses, candump.

The tests marked ``socketcan`` run where the kernel has SocketCAN and an up CAN FD
interface (``vcan0``, or ``$EXO_HIL_SOCKETCAN_CHANNEL``) -- inside ``tools/vcan-vm``
or on any Linux machine with vcan -- and skip with the reason otherwise. With
``EXO_HIL_REQUIRE_SOCKETCAN=1`` (set by ``tools/ci_socketcan.sh``) a missing
SocketCAN or candump is a failure instead of a skip.
"""

from __future__ import annotations

import os
import shutil
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import can
import pytest
from socketcan_support import CHANNEL_ENV, REQUIRE_ENV, Candump, socketcan_unavailable


def _skip_or_fail(reason: str) -> None:
    if os.environ.get(REQUIRE_ENV, "") not in ("", "0"):
        pytest.fail(f"{REQUIRE_ENV} is set, but {reason}", pytrace=False)
    pytest.skip(reason)


@pytest.fixture(scope="session")
def socketcan_channel() -> str:
    """The SocketCAN channel under test; skips (or fails, see module doc) without one."""
    channel = os.environ.get(CHANNEL_ENV, "vcan0")
    reason = socketcan_unavailable(channel)
    if reason is not None:
        _skip_or_fail(reason)
    return channel


@pytest.fixture(autouse=True)
def _socketcan_present(request: pytest.FixtureRequest) -> None:
    if request.node.get_closest_marker("socketcan") is not None:
        request.getfixturevalue("socketcan_channel")


@pytest.fixture
def open_socketcan(socketcan_channel: str) -> Iterator[Callable[..., can.BusABC]]:
    """Open python-can ``socketcan`` buses on the channel (FD unless ``fd=False``);
    all are shut down at teardown."""
    buses: list[can.BusABC] = []

    def _open(**kwargs: Any) -> can.BusABC:
        kwargs.setdefault("fd", True)
        bus = can.Bus(interface="socketcan", channel=socketcan_channel, **kwargs)
        buses.append(bus)
        return bus

    yield _open
    for bus in buses:
        bus.shutdown()


@pytest.fixture
def candump(
    socketcan_channel: str, open_socketcan: Callable[..., can.BusABC], tmp_path: Path
) -> Iterator[Candump]:
    """A started :class:`Candump` on the channel (skips without can-utils)."""
    exe = shutil.which("candump")
    if exe is None:
        _skip_or_fail("can-utils' candump is not on PATH (apt-get install can-utils)")
    assert exe is not None
    dump = Candump(exe, socketcan_channel, tmp_path / "candump.log", open_socketcan())
    try:
        dump.start()
        yield dump
    finally:
        dump.close()
