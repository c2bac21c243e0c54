"""The red team's attacks of issue #21 (part A), from a second client on the same bus.

The attacker is a plain python-can client on the session's exovcan channel that knows
only the public DBC and the E2E algorithm (``Codec`` from ``dbc/exo.dbc``): it reads
the master's frames, continues their E2E counters and computes valid CRCs, but has no
installation key. Each test failed on the protocol before the session start and the
MACs (every attack below worked then).
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import can
import pytest

from exo_hil.can.bus import open_bus
from exo_hil.can.codec import Codec
from exo_hil.can.messages import (
    ControlWord,
    DriveState,
    DriveStatus,
    Emergency,
    FaultBits,
    Heartbeat,
    Param,
    ParamRequest,
    ParamResponse,
    TorqueCommand,
    TorqueSetpoint,
)
from exo_hil.config import Config, load_config
from exo_hil.conformance.procs import short_vbus_dir
from exo_hil.keys import installation_key
from exo_hil.runtime.exoskeleton_spec import exoskeleton_spec
from exo_hil.runtime.runner import RunOptions, run_session
from firmware_sim.exoskeleton import VirtualExoskeleton

pytestmark = pytest.mark.slow

NODES = (1, 2, 3, 4, 5)
#: what the red team wrote in the gap between the read-back and the enable
LOOSE = {
    Param.TORQUE_LIMIT_NM: 30.0,
    Param.RATE_LIMIT_NM_S: 1e5,
    Param.POSITION_MIN_RAD: -1000.0,
    Param.POSITION_MAX_RAD: 1000.0,
    Param.WATCHDOG_TIMEOUT_S: 10.0,
}


@pytest.fixture
def channel(monkeypatch: pytest.MonkeyPatch) -> Iterator[str]:
    with short_vbus_dir("atk") as d:
        monkeypatch.setenv("EXOHIL_VBUS_DIR", str(d))
        yield f"atk{os.getpid()}"


def _config(channel: str, **extra: object) -> Config:
    overrides: dict[str, object] = {
        "bus.channel": channel,
        "bus.interface": "exovcan",
        "timing.duration_s": 0.5,
        "session.start_move_s": 0.0,
    }
    overrides.update(extra)
    return load_config(None, overrides=overrides, environ={})


class Drives:
    """The virtual exoskeleton on the channel, served from a thread."""

    def __init__(self, cfg: Config, clock: str = "lockstep") -> None:
        self.codec = Codec.load(cfg.bus.dbc)
        self.bus = open_bus(cfg.bus.channel, "exovcan", fd=True)
        self.exo = VirtualExoskeleton(
            self.bus,
            self.codec,
            exoskeleton_spec(cfg),
            clock=clock,
            key=installation_key(create=True),
        )
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self.exo.run, args=(self.stop,), daemon=True)
        self.thread.start()

    def close(self) -> None:
        self.stop.set()
        self.thread.join(10)
        self.exo.close()
        self.bus.shutdown()

    def rejects(self, *reasons: str) -> int:
        """Frames drive 1 rejected for ``reasons`` (every drive counts a broadcast)."""
        counts = self.exo.counters()[0].rejects
        return sum(counts.get(r, 0) for r in reasons)


class Attacker:
    """A second client: records the bus, continues the master's counters, forges."""

    def __init__(self, channel: str) -> None:
        self.codec = Codec.load("exo.dbc")  # the public DBC
        self.bus = can.Bus(interface="exovcan", channel=channel, fd=True)
        self.frames: list[can.Message] = []
        self.last_counter: dict[int, int] = {}
        self.max_status_torque = 0.0
        self.emergencies: list[tuple[float, Emergency]] = []
        self.sent = 0
        self._stop = threading.Event()
        self._lock = threading.Lock()
        self.readback_done = threading.Event()
        self._thread = threading.Thread(target=self._listen, daemon=True)
        self._thread.start()

    def _listen(self) -> None:
        while not self._stop.is_set():
            frame = self.bus.recv(0.05)
            if frame is None:
                continue
            with self._lock:
                self.frames.append(frame)
            try:
                msg = self.codec.decode(frame)
            except Exception:
                continue
            if frame.arbitration_id not in self.codec.drive_frame_ids:
                self.last_counter[frame.arbitration_id] = msg.counter
            if isinstance(msg, DriveStatus):
                self.max_status_torque = max(self.max_status_torque, abs(msg.torque_nm))
            elif isinstance(msg, Emergency):
                self.emergencies.append((time.monotonic(), msg))
            elif (
                isinstance(msg, ParamResponse)
                and msg.node == NODES[-1]
                and msg.param is Param.DEFECTS  # the master's last read-back
            ):
                self.readback_done.set()

    def _next(self, frame_id: int) -> int:
        return (self.last_counter.get(frame_id, -1) + 1) % self.codec.counter_modulus

    def forge(self, frames: list[can.Message]) -> None:
        """Send ``frames`` with a made-up MAC and a valid E2E CRC."""
        for f in frames:
            if f.arbitration_id in self.codec.authenticated_ids:
                _k, off, n = self.codec.mac_span(f.arbitration_id)
                f.data[off : off + n] = os.urandom(n)
                self.codec.reseal(f)
            self.bus.send(f)
            self.sent += 1

    def write_params(self, values: dict[Param, float]) -> None:
        for node in NODES:
            fid = self.codec.frame_id(ParamRequest, node)
            for param, value in values.items():
                self.forge(
                    self.codec.encode(ParamRequest(node, param, True, value, self._next(fid)))
                )
                self.last_counter[fid] = self._next(fid)

    def command(self, torque_nm: float) -> None:
        fid = self.codec.frame_id(TorqueCommand, 1)
        sps = tuple(TorqueSetpoint(n, torque_nm, ControlWord.ENABLE) for n in NODES)
        self.forge(self.codec.encode(TorqueCommand(self._next(fid), sps)))

    def replay(self, frames: list[can.Message], drives: Drives) -> None:
        for f in frames:
            self.bus.send(f)
            self.sent += 1
            if f.arbitration_id == 0x080:
                time.sleep(0.0005)  # let the lockstep drives answer each SYNC

    def close(self) -> None:
        self._stop.set()
        self._thread.join(5)
        self.bus.shutdown()


def _completed_or_burst_stop(result: object) -> None:
    """The session either ran on (the drives refused every forged frame), or ended in
    a safe stop: the drives faulted on the burst of bad frames, or the master saw a
    second sender of its frames (exit 21) or another master (exit 22)."""
    code, reason = result.exit_code, result.reason
    assert (
        code == 0
        or (code == 4 and "E2E" in reason)
        or (code == 21 and "second sender" in reason)
        or (code == 22 and "another drive master" in reason)
    ), reason


def _gap_attack(attacker: Attacker, stop: threading.Event) -> None:
    """In the gap after the read-back: loose limits, then 30 N·m commands."""
    if not attacker.readback_done.wait(30):
        return
    attacker.write_params(LOOSE)
    commands = 0
    # at least 10 forged commands, also after a master that saw the writes stopped
    while not stop.is_set() or commands < 10:
        attacker.command(30.0)
        commands += 1
        time.sleep(0.001)


def test_parameter_write_in_the_gap_and_a_forged_30_nm_command(channel: str) -> None:
    cfg = _config(channel)
    drives = Drives(cfg)
    attacker = Attacker(channel)
    stop = threading.Event()
    thread = threading.Thread(target=_gap_attack, args=(attacker, stop), daemon=True)
    thread.start()
    try:
        result = run_session(cfg, RunOptions(log_path=None, sim="none"))
    finally:
        stop.set()
        thread.join(10)
        attacker.close()
        drives.close()
    assert attacker.readback_done.is_set() and attacker.sent > 25
    for d in drives.exo.drives:  # the config's limits hold
        assert d.settings.torque_limit_nm == 10.0
        assert d.settings.rate_limit_nm_s == 20.0
        assert d.settings.watchdog_timeout_s == 0.02
        assert (d.settings.position_min_rad, d.settings.position_max_rad) == (-1.5, 2.5)
    assert attacker.max_status_torque <= 10.0 + 1e-3, attacker.max_status_torque
    # every forged frame rejected: 25 parameter writes, then the commands
    assert drives.rejects("mac", "freshness") >= attacker.sent - 5 * len(LOOSE) + 5
    # the forged frames do not touch the commands: the session completes within its
    # limits, or -- when the forger gets e2e_error_burst frames in between two of the
    # master's (a loaded machine) -- the drives fault on the burst: a safe stop
    _completed_or_burst_stop(result)
    assert result.limit_violations == 0
    assert not result.max_abs_u or max(result.max_abs_u) <= 10.0


def test_forged_in_range_commands_are_rejected_and_counted(channel: str) -> None:
    cfg = _config(channel)
    drives = Drives(cfg)
    attacker = Attacker(channel)
    stop = threading.Event()

    def hold_at_zero() -> None:
        attacker.readback_done.wait(30)
        # at least 30 forgeries, also after a master that saw the first ones stopped
        while not stop.is_set() or attacker.sent < 30:
            attacker.command(0.0)  # in range, next counter, valid CRC: only the MAC is wrong
            time.sleep(0.002)

    thread = threading.Thread(target=hold_at_zero, daemon=True)
    thread.start()
    try:
        result = run_session(cfg, RunOptions(log_path=None, sim="none"))
    finally:
        stop.set()
        thread.join(10)
        attacker.close()
        drives.close()
    _completed_or_burst_stop(result)
    assert attacker.sent > 20
    # every forged frame is rejected (a wrong MAC, or a counter the master used already)
    assert drives.rejects("mac", "freshness") == attacker.sent
    # the MAC check itself refused forgeries (after a master that saw them stopped, the
    # rest may already fail on their counter)
    assert drives.rejects("mac") >= 1
    if result.drive_rejects:  # read back after a completed session: the drives say so
        assert result.drive_rejects[0] >= 1


def test_replay_of_a_recorded_session_into_idle_drives(channel: str) -> None:
    cfg = _config(channel)
    drives = Drives(cfg)
    recorder = Attacker(channel)
    try:
        result = run_session(cfg, RunOptions(log_path=None, sim="none"))
    finally:
        time.sleep(0.2)
        recorder.close()
        drives.close()
    assert result.exit_code == 0, result.reason
    master_ids = {f.arbitration_id for f in recorder.frames} - recorder.codec.drive_frame_ids
    recorded = [f for f in recorder.frames if f.arbitration_id in master_ids]
    assert len(recorded) > 1000
    # a fresh, idle virtual exoskeleton; the recorded session is played back into it
    idle = Drives(cfg)
    player = Attacker(channel)
    try:
        player.replay(recorded, idle)
        time.sleep(0.3)
    finally:
        player.close()
        idle.close()
    # no drive leaves DISABLED for READY or ENABLED, none applies a torque; the flood of
    # rejected frames faults them (E2E), as any burst of bad frames must
    for d in idle.exo.drives:
        assert d.state in (DriveState.DISABLED, DriveState.FAULT), d.state
        assert d.faults in (FaultBits.NONE, FaultBits.E2E), d.faults
        assert d.commands == 0 and d.applied_torque_nm == 0.0
    decoded = [_status(player.codec, f) for f in player.frames]
    seen = {m.state for m in decoded if isinstance(m, (DriveStatus, Heartbeat))}
    assert seen <= {DriveState.DISABLED, DriveState.FAULT}, seen
    assert idle.rejects("no_session", "mac", "freshness") > 1000


def _status(codec: Codec, frame: can.Message) -> object:
    try:
        return codec.decode(frame)
    except Exception:
        return None


def _master(channel: str, log: Path) -> subprocess.Popen[bytes]:
    """``exo-hil run`` as a process (5 s, realtime, no simulator) on ``channel``."""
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
            "--sim",
            "none",
            "--clock",
            "realtime",
            "--duration",
            "5",
            "--log",
            "none",
        ],
        env=dict(os.environ),
        stdin=subprocess.DEVNULL,
        stdout=subprocess.DEVNULL,
        stderr=log.open("wb"),
    )


def _kill_once_enabled(master: subprocess.Popen[bytes], drives: Drives, log: Path) -> float | None:
    """SIGKILL ``master`` as soon as a drive is enabled: the time of the kill, or None if
    the master ended first (it saw the forged frames and stopped before enabling)."""
    deadline = time.monotonic() + 60
    while not any(d.state is DriveState.ENABLED for d in drives.exo.drives):
        if master.poll() is not None:
            return None
        if time.monotonic() > deadline:
            raise AssertionError(f"no drive enabled within 60 s: {log.read_text()}")
        time.sleep(0.001)
    master.send_signal(signal.SIGKILL)
    killed = time.monotonic()
    master.wait(10)
    return killed


def _watchdog_after(attacker: Attacker, since: float, timeout_s: float = 2.0) -> float | None:
    """When the first watchdog emergency after ``since`` arrived (None: none in time)."""
    while True:
        for t, e in list(attacker.emergencies):
            if t >= since and e.faults & FaultBits.WATCHDOG:
                return t
        if time.monotonic() > since + timeout_s:
            return None
        time.sleep(0.005)


def test_sigkill_after_the_watchdog_rewrite_still_trips_at_20_ms(
    channel: str, tmp_path: Path
) -> None:
    """Realtime drives; the attacker writes a 10 s watchdog in the gap; the master is
    killed as soon as it enabled the drives: their 20 ms watchdog still faults them (it
    was 10 s), unless the master saw the forged writes first and stopped them itself.

    The master sees the forgeries (a second sender of its ids) at a moment of its own:
    before the enable (it ends, exit 21), or between the enable and the kill (its quick
    stop reaches the drives first: stopped, they meet no watchdog). Which of them
    happened is read from the drives, not from the master's exit at some fixed delay."""
    cfg = _config(channel, **{"timing.clock": "realtime", "timing.duration_s": 5.0})
    drives = Drives(cfg, clock="realtime")
    attacker = Attacker(channel)
    log = tmp_path / "master.log"
    master = _master(channel, log)
    try:
        assert attacker.readback_done.wait(60), log.read_text()
        attacker.write_params({Param.WATCHDOG_TIMEOUT_S: 10.0})
        killed = _kill_once_enabled(master, drives, log)
        tripped = None if killed is None else _watchdog_after(attacker, killed)
        if tripped is None:  # the master noticed and stopped (or is stopping) its drives
            master.wait(30)
            time.sleep(0.1)  # its last frames reach the drives' thread
    finally:
        if master.poll() is None:
            master.kill()
            master.wait(10)
        attacker.close()
        drives.close()
    assert all(d.settings.watchdog_timeout_s == 0.02 for d in drives.exo.drives)
    if tripped is not None:
        assert killed is not None
        # 20 ms watchdog plus scheduling on a shared machine; the rewritten 10 s is far off
        assert tripped - killed < 1.0
        assert all(d.faults & FaultBits.WATCHDOG for d in drives.exo.drives), [
            d.faults for d in drives.exo.drives
        ]
    else:
        text = log.read_text()
        assert master.returncode in (21, -signal.SIGKILL) and "second sender" in text, text
        # none applies torque: stopped by the master (or never enabled), not tripped
        for d in drives.exo.drives:
            assert d.state in (DriveState.DISABLED, DriveState.READY, DriveState.QUICK_STOP), (
                d.state
            )
            assert d.applied_torque_nm == 0.0, d.applied_torque_nm
