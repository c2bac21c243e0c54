"""Open a python-can bus: real SocketCAN when the kernel has it, else ``exovcan``.

Everything downstream takes the returned ``can.BusABC``; nothing wraps python-can.
"""

from __future__ import annotations

import logging
import os
import socket
from typing import Any

import can

from exo_hil.errors import BusError

__all__ = ["open_bus", "socketcan_available"]

_log = logging.getLogger(__name__)


def socketcan_available(channel: str) -> bool:
    """True if ``channel`` is a kernel network interface and AF_CAN sockets work."""
    if not os.path.exists(f"/sys/class/net/{channel}"):
        return False
    family = getattr(socket, "AF_CAN", None)
    if family is None:
        return False
    try:
        s = socket.socket(family, socket.SOCK_RAW, getattr(socket, "CAN_RAW", 1))
    except OSError:
        return False
    s.close()
    return True


def open_bus(
    channel: str,
    interface: str = "auto",
    *,
    fd: bool = True,
    receive_own_messages: bool = False,
    **kwargs: Any,
) -> can.BusABC:
    """Open ``channel`` on ``interface`` (``"auto"``, or any python-can interface name).

    ``auto`` picks ``socketcan`` when the kernel has that interface and AF_CAN
    works, otherwise the built-in cross-process ``exovcan`` bus with the same
    channel name (logged once at INFO). Any failure to open, including the plain
    ``OSError`` python-can's socketcan raises on kernels without CAN, becomes a
    :class:`~exo_hil.errors.BusError` naming interface and channel.
    """
    chosen = interface
    if interface == "auto":
        if socketcan_available(channel):
            chosen = "socketcan"
        else:
            chosen = "exovcan"
            _log.info(
                "no SocketCAN interface %r on this kernel: using exovcan %r", channel, channel
            )
    try:
        bus: can.BusABC = can.Bus(
            channel=channel,
            interface=chosen,
            fd=fd,
            receive_own_messages=receive_own_messages,
            **kwargs,
        )
    except Exception as err:  # python-can raises CanError, OSError, ValueError, ImportError...
        detail = " ".join(str(err).split()) or type(err).__name__
        raise BusError(
            f"cannot open CAN bus: interface {chosen!r}, channel {channel!r}: {detail}"
        ) from err
    return bus
