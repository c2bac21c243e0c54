"""Helpers of the SocketCAN tests: SocketCAN detection, candump as a subprocess."""

from __future__ import annotations

import re
import shutil
import signal
import socket
import subprocess
import time
from collections.abc import Callable
from pathlib import Path

import can

CHANNEL_ENV = "EXO_HIL_SOCKETCAN_CHANNEL"
REQUIRE_ENV = "EXO_HIL_REQUIRE_SOCKETCAN"
CANFD_MTU = 72
IFF_UP = 0x1
#: Generous: Python in the VM (TCG) runs ~15x slower than on the host.
RECV_TIMEOUT_S = 5.0
#: How long "nothing arrives" is watched for.
QUIET_S = 0.3
#: Frames with this (29-bit) id mark candump's progress; no DBC uses it.
MARKER_ID = 0x1FFFFFF0

_CANDUMP_LINE = re.compile(
    r"\((?P<ts>\d+\.\d+)\) (?P<channel>\S+) (?P<id>[0-9A-F]{3}|[0-9A-F]{8})"
    r"(?:#(?P<rtr>R\d?)|##(?P<flags>[0-9A-F])(?P<fd_data>(?:[0-9A-F]{2})*)"
    r"|#(?P<data>(?:[0-9A-F]{2})*))"
)


def socketcan_unavailable(channel: str) -> str | None:
    """Why SocketCAN on ``channel`` cannot be tested here, or None if it can."""
    family = getattr(socket, "AF_CAN", None)
    if family is None:
        return "no SocketCAN: this Python has no socket.AF_CAN"
    try:
        sock = socket.socket(family, socket.SOCK_RAW, socket.CAN_RAW)
    except OSError as err:
        return f"no SocketCAN: AF_CAN not supported by this kernel ({err.strerror})"
    with sock:
        try:
            sock.bind((channel,))
        except OSError as err:
            return (
                f"no {channel} interface ({err.strerror}); create it: sudo modprobe vcan; "
                f"sudo ip link add dev {channel} type vcan; sudo ip link set {channel} mtu 72; "
                f"sudo ip link set up {channel}"
            )
    sysfs = Path("/sys/class/net") / channel
    mtu = int((sysfs / "mtu").read_text())
    if mtu != CANFD_MTU:
        return (
            f"{channel} is not CAN FD: MTU {mtu}, expected {CANFD_MTU} "
            f"(sudo ip link set {channel} down mtu 72 up)"
        )
    if not int((sysfs / "flags").read_text(), 16) & IFF_UP:
        return f"{channel} is down (sudo ip link set up {channel})"
    return None


def parse_candump_line(line: str) -> can.Message:
    """One ``candump -L`` line as a ``can.Message``; ValueError if it is not one."""
    m = _CANDUMP_LINE.fullmatch(line.strip())
    if m is None:
        raise ValueError(f"expected a candump -L line, got {line!r}")
    flags = int(m["flags"] or "0", 16)
    data = m["fd_data"] if m["flags"] is not None else m["data"] or ""
    return can.Message(
        timestamp=float(m["ts"]),
        channel=m["channel"],
        arbitration_id=int(m["id"], 16),
        is_extended_id=len(m["id"]) == 8,
        is_remote_frame=m["rtr"] is not None,
        is_fd=m["flags"] is not None,
        bitrate_switch=bool(flags & 0x1),
        error_state_indicator=bool(flags & 0x2),
        data=bytes.fromhex(data),
    )


class Candump:
    """``candump -L CHANNEL`` (can-utils) as a subprocess writing a log file.

    ``start`` returns once candump demonstrably receives (a marker frame it logged);
    ``stop(expect)`` waits until it logged ``expect`` frames besides the markers.
    """

    def __init__(self, exe: str, channel: str, log: Path, marker_bus: can.BusABC):
        self.exe = exe
        self.channel = channel
        self.log = log
        self.marker_bus = marker_bus
        self.proc: subprocess.Popen[bytes] | None = None

    def lines(self) -> list[str]:
        """The logged lines, marker frames excluded."""
        text = self.log.read_text() if self.log.exists() else ""
        return [ln for ln in text.splitlines() if f" {MARKER_ID:08X}#" not in ln]

    def _wait(self, done: Callable[[], bool], what: str, timeout_s: float) -> None:
        deadline = time.monotonic() + timeout_s
        while not done():
            assert self.proc is not None
            if self.proc.poll() is not None:
                err = self.log.with_suffix(".err").read_text().strip()
                raise AssertionError(f"candump exited ({self.proc.returncode}): {err}")
            if time.monotonic() > deadline:
                raise AssertionError(f"candump: {what} within {timeout_s} s")
            time.sleep(0.02)

    def start(self, timeout_s: float = 20.0) -> None:
        with self.log.open("wb") as out, self.log.with_suffix(".err").open("wb") as err:
            # candump's stdout is a file: keep it line-buffered where stdbuf exists.
            stdbuf = ["stdbuf", "-oL"] if shutil.which("stdbuf") else []
            self.proc = subprocess.Popen(
                [*stdbuf, self.exe, "-L", self.channel],
                stdin=subprocess.DEVNULL,
                stdout=out,
                stderr=err,
            )

        def marker_seen() -> bool:
            self.marker_bus.send(can.Message(arbitration_id=MARKER_ID, data=b"sync"))
            return f" {MARKER_ID:08X}#" in self.log.read_text()

        self._wait(marker_seen, "no marker frame logged", timeout_s)

    def stop(self, expect: int, timeout_s: float = 20.0) -> list[str]:
        """Wait for ``expect`` logged frames, end candump, return the log's lines."""
        try:
            self._wait(
                lambda: len(self.lines()) >= expect, f"{expect} frames not logged", timeout_s
            )
        finally:
            self.close()
        return self.lines()

    def close(self) -> None:
        if self.proc is not None and self.proc.poll() is None:
            self.proc.send_signal(signal.SIGINT)
            try:
                self.proc.wait(timeout=5)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
