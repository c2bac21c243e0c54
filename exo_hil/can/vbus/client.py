"""``ExoVirtualBus``: the python-can interface ``exovcan`` (cross-process virtual CAN).

Registered through the ``can.interface`` entry point, so
``can.Bus(interface="exovcan", channel="vcan0")``, ``python -m can.logger -i exovcan
-c vcan0`` and ``python -m can.viewer -i exovcan -c vcan0`` work from any process of
the same user. The first client starts the broker (:mod:`exo_hil.can.vbus.broker`).
"""

from __future__ import annotations

import collections
import logging
import os
import select
import socket
from typing import Any

import can
from can import CanProtocol

from exo_hil.can.vbus import protocol

_log = logging.getLogger(__name__)


class ExoVirtualBus(can.BusABC):
    """A client of the ``exovcan`` broker on one channel.

    Parameters
    ----------
    channel
        Channel name (any string; ``"vcan0"`` by default). Every frame sent on a
        channel reaches every other client of that channel.
    receive_own_messages
        Also receive the frames this bus sends (``is_rx`` False on them).
    fd
        Whether this client may send CAN FD frames (it always receives them).
    vbus_dir
        Rendezvous directory; default ``$EXOHIL_VBUS_DIR`` or the per-user one.
    autostart
        Start a broker if none is running (default True).
    """

    def __init__(
        self,
        channel: Any = "vcan0",
        can_filters: Any = None,
        receive_own_messages: bool = False,
        fd: bool = True,
        vbus_dir: str | os.PathLike[str] | None = None,
        autostart: bool = True,
        **kwargs: Any,
    ) -> None:
        name = str(channel if channel is not None else "vcan0")
        self._sock: socket.socket | None = None
        sock, reply = protocol.connect(
            {"op": "hello", "role": "bus", "channel": name, "own": bool(receive_own_messages)},
            vbus_dir,
            autostart=autostart,
        )
        self._sock = sock
        self._recv = sock.recv
        self._send = sock.send
        self._poll = select.poll()
        self._poll.register(sock.fileno(), select.POLLIN)
        self._channel_name = name
        self._backlog: collections.deque[bytes] = collections.deque()
        self._fd = bool(fd)
        self._can_protocol = CanProtocol.CAN_FD if fd else CanProtocol.CAN_20
        self.channel_info = f"exovcan channel {name!r} (broker pid {reply.get('pid')})"
        super().__init__(channel=name, can_filters=can_filters, **kwargs)

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        if msg.is_fd and not self._fd:
            raise can.CanOperationError("exovcan: CAN FD frame on a bus opened with fd=False")
        if self._sock is None:
            raise can.CanOperationError("exovcan: bus is shut down")
        try:
            self._send(protocol.pack_frame(msg))
        except OSError as err:
            raise can.CanOperationError(f"exovcan: send failed: {err}") from err

    def send_batch(self, msgs: list[can.Message]) -> None:
        """Send several frames as one datagram (delivered in order, back to back)."""
        if len(msgs) == 1:
            self.send(msgs[0])
            return
        if any(m.is_fd for m in msgs) and not self._fd:
            raise can.CanOperationError("exovcan: CAN FD frame on a bus opened with fd=False")
        if self._sock is None:
            raise can.CanOperationError("exovcan: bus is shut down")
        try:
            self._send(protocol.pack_batch([protocol.pack_frame(m) for m in msgs]))
        except OSError as err:
            raise can.CanOperationError(f"exovcan: send failed: {err}") from err

    def recv(self, timeout: float | None = None) -> can.Message | None:
        """The next frame. Without filters, a frame left over from a batch datagram, or
        a poll that must not wait, skips python-can's filter and timeout loop (which
        costs more than the receive itself); anything else goes through it."""
        if self._filters is None:
            if self._backlog:
                return protocol.unpack_frame(self._backlog.popleft(), self._channel_name)
            if timeout is not None and timeout <= 0:
                return self._recv_internal(0.0)[0]
        return super().recv(timeout)

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        if self._backlog:
            return protocol.unpack_frame(self._backlog.popleft(), self._channel_name), False
        if self._sock is None:
            raise can.CanOperationError("exovcan: bus is shut down")
        try:
            pkt = self._recv(protocol.MAX_PACKET + 1024, socket.MSG_DONTWAIT)
        except BlockingIOError:
            ms = -1 if timeout is None else max(0, int(timeout * 1000 + 0.999))
            if not self._poll.poll(ms):
                return None, False
            try:
                pkt = self._recv(protocol.MAX_PACKET + 1024, socket.MSG_DONTWAIT)
            except BlockingIOError:
                return None, False
        except OSError as err:
            raise can.CanOperationError(f"exovcan: receive failed: {err}") from err
        if not pkt:
            raise can.CanOperationError("exovcan: the broker closed the connection")
        if pkt[0] == protocol.KIND_BATCH:
            frames = protocol.split_batch(pkt)
            if not frames:
                return None, False
            self._backlog.extend(frames[1:])
            pkt = frames[0]
        elif pkt[0] != protocol.KIND_FRAME:
            return None, False  # a late control reply
        return protocol.unpack_frame(pkt, self._channel_name), False

    def fileno(self) -> int:
        if self._sock is None:
            return -1
        return self._sock.fileno()

    def shutdown(self) -> None:
        if self._sock is not None:
            try:
                self._sock.close()
            finally:
                self._sock = None
        super().shutdown()

    @staticmethod
    def _detect_available_configs() -> list[can.typechecking.AutoDetectedConfig]:
        return [{"interface": "exovcan", "channel": "vcan0"}]
