"""Issue #21 item 5 and #19 item 3, as a user meets them: a broker killed under a
running session, a master SIGKILLed under its simulator, and a second session on a
bus that already has a drive master."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path

import can

from exo_hil.can import vbus
from exo_hil.can.codec import Codec
from exo_hil.can.messages import DriveState, DriveStatus, Emergency, FaultBits, TorqueCommand

CODEC = Codec.load("exo.dbc")
NODES = (1, 2, 3, 4, 5)


class Listener:
    """A third client on the channel: every decoded frame with its arrival time."""

    def __init__(self, channel: str) -> None:
        self.bus = can.Bus(interface="exovcan", channel=channel, fd=True)
        self.heard: list[tuple[float, object]] = []
        self.commands = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        cmd_id = CODEC.frame_id(TorqueCommand, 1)
        while not self._stop.is_set():
            try:
                frame = self.bus.recv(0.05)
            except can.CanError:
                return  # the broker is gone
            if frame is None:
                continue
            if frame.arbitration_id == cmd_id:
                self.commands += 1
                continue
            try:
                self.heard.append((time.monotonic(), CODEC.decode(frame)))
            except Exception:
                continue

    def wait(self, done: Callable[[], bool], timeout_s: float, what: str) -> None:
        deadline = time.monotonic() + timeout_s
        while not done():
            if time.monotonic() > deadline:
                raise AssertionError(f"timed out waiting for {what}")
            time.sleep(0.02)

    def close(self) -> None:
        self._stop.set()
        self._thread.join(5)
        self.bus.shutdown()


def _run(channel: str, *extra: str, duration: float = 30.0) -> subprocess.Popen[str]:
    return subprocess.Popen(
        [
            sys.executable,
            "-m",
            "exo_hil",
            "run",
            "--bus",
            channel,
            "--interface",
            "exovcan",
            "--duration",
            str(duration),
            "--log",
            "none",
            *extra,
        ],
        stdin=subprocess.DEVNULL,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )


def _children(pid: int) -> list[int]:
    try:
        text = Path(f"/proc/{pid}/task/{pid}/children").read_text()
    except OSError:
        return []
    return [int(p) for p in text.split()]


def _alive(pid: int) -> bool:
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except OSError:
        return False
    return fields[0] != "Z"


def _kill(proc: subprocess.Popen[str]) -> None:
    if proc.poll() is None:
        proc.kill()
    proc.communicate(timeout=30)


def test_a_broker_killed_mid_session_is_a_one_line_error_and_a_safe_stop(
    vbus_dir: Path,
) -> None:
    listener = Listener("brk")
    run = _run("brk", "--sim", "process")
    try:
        listener.wait(lambda: listener.commands > 300, 90, "the session's commands")
        pid = vbus.broker_pid(vbus_dir)
        assert pid and pid > 0
        os.kill(pid, signal.SIGKILL)
        out, err = run.communicate(timeout=60)
    finally:
        _kill(run)
        listener.close()
    # whichever side meets the dead broker first: the master (the bus failed, exit 24)
    # or the virtual exoskeleton (it exits; its drives' watchdog faults them: exit 4/5)
    assert run.returncode in (4, 5, 24), err
    assert "Traceback" not in err
    errors = [line for line in err.splitlines() if line.startswith("exo-hil: error:")]
    assert len(errors) == 1, err
    assert (
        errors[0].startswith("exo-hil: error: the bus failed (interface 'exovcan', channel 'brk')")
        or "the broker closed the connection" in errors[0]
    ), err
    assert "safe stop" in err  # the safe stop was tried, and said so
    assert "the bus failed" in out or "broker closed the connection" in out  # the summary


def _reported_safe(heard: list[tuple[float, object]], since: float, node: int) -> bool:
    for t, msg in heard:
        if t < since or getattr(msg, "node", None) != node:
            continue
        if isinstance(msg, (DriveStatus, Emergency)) and msg.faults & FaultBits.WATCHDOG:
            return True
    return False


def test_a_sigkilled_master_leaves_its_drives_in_a_reported_safe_state(vbus_dir: Path) -> None:
    """Lockstep drives keep no time without SYNCs: the simulator exiting on its
    parent-death watch must first trip every drive's watchdog and say so on the bus."""
    listener = Listener("kil")
    run = _run("kil", "--sim", "process")
    try:
        listener.wait(lambda: listener.commands > 500, 90, "the session's commands")
        enabled = [m for _, m in listener.heard[-20:] if isinstance(m, DriveStatus)]
        assert enabled and all(m.state is DriveState.ENABLED for m in enabled)
        firmware = _children(run.pid)
        assert len(firmware) == 1, firmware
        killed_at = time.monotonic()
        run.send_signal(signal.SIGKILL)
        run.wait(10)
        listener.wait(lambda: not _alive(firmware[0]), 30, "the simulator to exit")
        time.sleep(0.3)  # what it sent before exiting has arrived
    finally:
        _kill(run)
        listener.close()
    missing = [n for n in NODES if not _reported_safe(listener.heard, killed_at, n)]
    assert not missing, f"drive(s) {missing} never reported a watchdog fault before the exit"


def test_a_second_session_on_a_bus_with_a_running_master_is_refused(vbus_dir: Path) -> None:
    # one first session for both second sessions, without a simulator and with its own
    first = _run("two", "--sim", "process")
    listener = Listener("two")
    seconds: dict[str, subprocess.CompletedProcess[str]] = {}
    try:
        try:
            listener.wait(lambda: listener.commands > 300, 90, "the first session's commands")
        except AssertionError:
            _kill(first)
            raise AssertionError(f"the first session: {first.stderr.read()}") from None
        for sim in ("none", "process"):
            seconds[sim] = subprocess.run(
                [sys.executable, "-m", "exo_hil", "run", "--bus", "two", "--interface",
                 "exovcan", "--sim", sim, "--duration", "1", "--log", "none"],
                capture_output=True, text=True, timeout=120, check=False,
            )  # fmt: skip
            assert first.poll() is None  # the first session goes on
    finally:
        first.send_signal(signal.SIGINT)
        try:
            first.communicate(timeout=60)
        finally:
            _kill(first)
            listener.close()
    for sim, second in seconds.items():
        assert second.returncode == 22, f"--sim {sim}: {second.stderr}"
        lines = second.stderr.strip().splitlines()
        assert len(lines) == 1, f"--sim {sim}: {second.stderr}"
        assert lines[0].startswith("exo-hil: error: another drive master on bus 'two': frames")
        assert "Sync (id 0x080)" in lines[0] and "; refusing to start" in lines[0]
