"""CiA 402 against the ``canopen`` library, both ways round.

- our master (the ``cia402`` profile) against a slave built from canopen's own
  ``LocalNode`` with the same EDS: a drive whose firmware no one here wrote;
- canopen's own ``RemoteNode``, unmodified, over exovcan against
  ``exo-hil firmware --profile cia402`` (slow: across processes);
- ``exo-hil run --profile cia402`` against the virtual exoskeleton, audited by
  ``exo-hil report`` (slow).
"""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import can
import canopen
import pytest

from exo_hil.can.messages import ControlWord, DriveState, Param, StopReason
from exo_hil.errors import DriveSettingsError
from exo_hil.profiles import cia402_frames as f
from exo_hil.profiles.cia402_master import Cia402Master, SdoAbortError
from exo_hil.profiles.cia402_od import eds_path

pytestmark = pytest.mark.timeout(120)
NODES = (1, 2)
PERIOD_S = 0.0025


class LocalCia402Drive:
    """A minimal CiA 402 slave: canopen's ``LocalNode`` (SDO server, NMT slave, PDO maps
    from the EDS) plus a power state machine and a 1-kg·m² joint, integrated per SYNC."""

    def __init__(self, network: canopen.Network, node: int) -> None:
        self.local = canopen.LocalNode(node, str(eds_path()))
        network.add_node(self.local)
        self.local.tpdo.read(from_od=True)
        self.local.rpdo.read(from_od=True)
        self.local.rpdo[1].add_callback(self._on_rpdo)
        network.subscribe(f.SYNC_ID, self._on_sync)
        network.subscribe(f.NMT_ID, self._on_nmt)
        self.nmt_commands: list[int] = []
        self._boot()
        self.statusword = f.SW_SWITCH_ON_DISABLED
        self.torque_raw = 0
        self.position_rad = 0.0
        self.velocity_rad_s = 0.0

    def _boot(self) -> None:
        # canopen's NmtSlave leaves the boot-up to the application (as at power-on):
        # the boot-up message, then pre-operational, where its heartbeat starts
        self.local.nmt.send_command(f.NmtCommand.RESET_COMMUNICATION)
        self.local.nmt.send_command(f.NmtCommand.ENTER_PRE_OPERATIONAL)

    def _on_nmt(self, can_id: int, data: bytearray, timestamp: float) -> None:
        if data[1] in (0, self.local.id):
            self.nmt_commands.append(data[0])
        resets = (f.NmtCommand.RESET_NODE, f.NmtCommand.RESET_COMMUNICATION)
        if data[0] in resets and data[1] in (0, self.local.id):
            self._boot()

    def _on_rpdo(self, pdo: canopen.pdo.PdoMap) -> None:
        cw = int(pdo["Controlword"].raw)
        self.torque_raw = int(pdo["Target torque"].raw)
        command = f.command_of(cw)
        enabled = self.statusword == f.SW_OPERATION_ENABLED
        if command is ControlWord.DISABLE:
            self.statusword = f.SW_SWITCH_ON_DISABLED
        elif command is ControlWord.READY:
            self.statusword = f.SW_READY_TO_SWITCH_ON
        elif command is ControlWord.ENABLE and self.statusword in (
            f.SW_READY_TO_SWITCH_ON,
            f.SW_OPERATION_ENABLED,
        ):
            self.statusword = f.SW_OPERATION_ENABLED
        elif command is ControlWord.QUICK_STOP and enabled:
            self.statusword = f.SW_QUICK_STOP_ACTIVE
        if self.statusword != f.SW_OPERATION_ENABLED:
            self.torque_raw = 0

    def _on_sync(self, can_id: int, data: bytearray, timestamp: float) -> None:
        if self.local.nmt.state != "OPERATIONAL":
            return
        limit = int(self.local.sdo["Max torque"].raw)
        applied = max(-limit, min(limit, self.torque_raw))
        torque_nm = applied * int(self.local.sdo["Motor rated torque"].raw) * 1e-6
        self.velocity_rad_s += torque_nm * PERIOD_S
        self.position_rad += self.velocity_rad_s * PERIOD_S
        increments = 2 * math.pi / 131072
        one, two = self.local.tpdo[1], self.local.tpdo[2]
        one["Statusword"].raw = self.statusword
        one["Position actual value"].raw = round(self.position_rad / increments)
        one["Torque actual value"].raw = applied
        two["Velocity actual value"].raw = round(self.velocity_rad_s / increments)
        one.transmit()
        two.transmit()


@pytest.fixture
def local_drives() -> Iterator[tuple[can.BusABC, list[LocalCia402Drive]]]:
    channel = f"cia402-local-{time.monotonic_ns()}"
    network = canopen.Network()
    network.connect(interface="virtual", channel=channel)
    drives = [LocalCia402Drive(network, node) for node in NODES]
    bus = can.Bus(interface="virtual", channel=channel)
    try:
        yield bus, drives
    finally:
        bus.shutdown()
        network.disconnect()


def _master(bus: can.BusABC) -> Cia402Master:
    return Cia402Master(bus, NODES, period_s=PERIOD_S, heartbeat_period_s=0.1)


def _cycle(master: Cia402Master, torque_nm: float, word: ControlWord) -> list:  # type: ignore[type-arg]
    master.send_torques([torque_nm] * len(NODES), word)
    master.send_sync()
    return master.collect_statuses(1.0)


def test_our_master_drives_a_canopen_local_node(local_drives) -> None:  # type: ignore[no-untyped-def]
    bus, drives = local_drives
    master = _master(bus)
    master.wait_for_drives(5.0, PERIOD_S)
    assert all(d.local.nmt.state == "OPERATIONAL" for d in drives)
    assert all(int(d.local.sdo[0x6060].raw) == f.MODE_CST for d in drives)  # written by SDO
    assert all(int(d.local.sdo[0x1006].raw) == 2500 for d in drives)
    # the session's read-back, in SI units, from the LocalNode's EDS defaults
    assert master.read_param(2, Param.TORQUE_LIMIT_NM) == pytest.approx(10.0)
    assert master.read_param(2, Param.RATE_LIMIT_NM_S) == pytest.approx(20.0)
    assert master.read_param(2, Param.WATCHDOG_TIMEOUT_S) == pytest.approx(0.02)
    assert master.read_param(2, Param.POSITION_MAX_RAD) == pytest.approx(2.49999, abs=1e-4)
    assert master.read_param(2, Param.POSITION_MIN_RAD) == pytest.approx(-1.49998, abs=1e-4)
    assert master.read_param(2, Param.VELOCITY_LIMIT_RAD_S) == pytest.approx(57 * math.pi / 30)
    assert master.read_param(2, Param.HEARTBEAT_PERIOD_S) == pytest.approx(0.1)
    assert master.read_param(2, Param.STOP_MODE) == 1.0
    assert master.read_param(2, Param.DEFECTS) == 0.0
    for word, want in ((ControlWord.READY, DriveState.READY),
                       (ControlWord.ENABLE, DriveState.ENABLED)):  # fmt: skip
        assert {s.state for s in _cycle(master, 0.0, word)} == {want}
    for _ in range(40):
        statuses = _cycle(master, 0.5, ControlWord.ENABLE)
    assert all(s.torque_nm == pytest.approx(0.5) for s in statuses)
    assert all(s.velocity_rad_s > 0.04 and s.position_rad > 0 for s in statuses)
    assert {s.state for s in _cycle(master, 0.0, ControlWord.QUICK_STOP)} == {DriveState.QUICK_STOP}
    assert {s.state for s in _cycle(master, 0.0, ControlWord.DISABLE)} == {DriveState.DISABLED}
    master.send_estop(StopReason.TEST)  # NMT stop to every node, then start again
    assert _until(lambda: all(d.nmt_commands[-2:] == [0x02, 0x01] for d in drives), 2)


def test_our_master_refuses_a_looser_heartbeat_consumer(local_drives) -> None:  # type: ignore[no-untyped-def]
    bus, drives = local_drives
    drives[1].local.sdo[0x1016][1].raw = (f.MASTER_NODE_ID << 16) | 1000  # 1 s
    with pytest.raises(DriveSettingsError, match=r"drive 2 heartbeat consumer .* 1 s"):
        _master(bus).wait_for_drives(5.0, PERIOD_S)


def test_sdo_abort_of_a_missing_object_is_reported(local_drives) -> None:  # type: ignore[no-untyped-def]
    bus, _ = local_drives
    master = _master(bus)
    with pytest.raises(SdoAbortError, match=r"0x6FFF sub 0: code 0x06020000"):
        master.sdo_read(1, 0x6FFF, 0)


def _until(cond: Callable[[], bool], timeout_s: float = 20.0) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if cond():
            return True
        time.sleep(0.02)
    return cond()


class _BootUps:
    """A node's boot-up messages, counted by canopen's heartbeat callback in its
    receive thread. canopen's ``wait_for_bootup`` sees a boot-up only if it is already
    waiting when it comes (armed after a fixed sleep, a loaded machine missed it), and
    a heartbeat that comes before the waiting thread looks overwrites it."""

    def __init__(self, node: canopen.RemoteNode) -> None:
        self.count = 0
        self._cond = threading.Condition()
        node.nmt.add_heartbeat_callback(self._on_state)

    def _on_state(self, state: int) -> None:
        if state == 0:  # boot-up
            with self._cond:
                self.count += 1
                self._cond.notify_all()

    def reset_and_wait(self, node: canopen.RemoteNode, timeout_s: float = 10.0) -> None:
        """NMT reset communication, then the node's next boot-up."""
        before = self.count
        node.nmt.state = "RESET COMMUNICATION"
        with self._cond:
            booted = self._cond.wait_for(lambda: self.count > before, timeout_s)
        assert booted, f"no boot-up within {timeout_s} s of the reset"


def _heartbeat_says(node: canopen.RemoteNode, state: str, timeout_s: float = 5.0) -> bool:
    """Whether a heartbeat within ``timeout_s`` says ``state``: one already on its way
    when the NMT command was sent still says the state before."""
    deadline = time.monotonic() + timeout_s
    while (left := deadline - time.monotonic()) > 0:
        try:
            node.nmt.wait_for_heartbeat(left)
        except canopen.nmt.NmtError:
            return False
        if node.nmt.state == state:
            return True
    return False


@pytest.mark.slow
def test_canopen_remote_node_against_the_virtual_drives(firmware, vbus_dir: Path) -> None:  # type: ignore[no-untyped-def]
    channel = "cia402-remote"
    network = canopen.Network()
    network.connect(interface="exovcan", channel=channel)
    try:
        node = canopen.RemoteNode(3, str(eds_path()))
        network.add_node(node)
        bootups = _BootUps(node)
        proc = firmware("--bus", channel, "--config", "cia402", "--profile", "cia402")
        # the boot-up message after a reset, then heartbeats in pre-operational
        bootups.reset_and_wait(node)
        assert _heartbeat_says(node, "PRE-OPERATIONAL")
        # SDO upload of the limit objects (the config's, in CiA 402 units)
        assert node.sdo["Max torque"].raw == 10000
        assert node.sdo["Motor rated torque"].raw == 1000
        assert node.sdo["Torque slope"].raw == 20000
        assert node.sdo[0x607D][1].raw == -31291 and node.sdo[0x607D][2].raw == 52151
        assert node.sdo["Max motor speed"].raw == 57
        assert node.sdo["Producer heartbeat time"].raw == 100
        assert node.sdo[0x1016][1].raw == 0x007F012C
        # SDO download, read back; a value out of range is aborted by the drive
        node.sdo["Max torque"].raw = 8000
        assert node.sdo["Max torque"].raw == 8000
        with pytest.raises(canopen.SdoAbortedError) as err:
            node.sdo["Max torque"].raw = 31000  # the drive's own range ends at 30 N·m
        assert err.value.code == 0x06090030
        # NMT state changes, seen in the heartbeat
        node.nmt.state = "OPERATIONAL"
        assert _heartbeat_says(node, "OPERATIONAL")
        # TPDOs after a SYNC, as the drive's own PDO configuration says (read by SDO)
        node.tpdo.read()
        assert [v.index for v in node.tpdo[1].map] == [0x6041, 0x6064, 0x6077]
        assert [v.index for v in node.tpdo[2].map] == [0x606C]
        received = threading.Event()
        node.tpdo[1].add_callback(lambda _pdo: received.set())  # armed before the SYNC
        network.sync.transmit()
        assert received.wait(5), "no TPDO 1 within 5 s of the SYNC"
        assert node.tpdo[1]["Statusword"].raw == f.SW_SWITCH_ON_DISABLED
        node.nmt.state = "PRE-OPERATIONAL"
        assert _heartbeat_says(node, "PRE-OPERATIONAL")
        bootups.reset_and_wait(node)
        assert proc.poll() is None
    finally:
        network.disconnect()


@pytest.mark.slow
def test_run_cia402_session_passes_the_report_audit(vbus_dir: Path, tmp_path: Path) -> None:
    log = tmp_path / "cia402.mcap"
    run = subprocess.run(
        [sys.executable, "-m", "exo_hil", "run", "--config", "cia402", "--profile", "cia402",
         "--bus", "cia402-run", "--interface", "exovcan", "--duration", "1.5",
         "--log", str(log), "--summary-json", str(tmp_path / "s.json")],
        capture_output=True, text=True, timeout=600, stdin=subprocess.DEVNULL,
        # the test is of the protocol, not of timing: a loaded machine may stall a while
        env={**os.environ, "EXOHIL_SESSION__STATUS_TIMEOUT_S": "5"},
    )  # fmt: skip
    assert run.returncode == 0, run.stdout + run.stderr
    summary = json.loads((tmp_path / "s.json").read_text())
    assert summary["limit_violations"] == 0 and summary["run_cycles"] == 600
    report = subprocess.run(
        [sys.executable, "-m", "exo_hil", "report", str(log), "--json", "--no-plots"],
        capture_output=True, text=True, timeout=300, stdin=subprocess.DEVNULL,
    )  # fmt: skip
    assert report.returncode == 0, report.stdout + report.stderr
    (audit,) = json.loads(report.stdout)["logs"]
    assert audit["verdict"] == "PASS" and audit["violations"] == 0
    assert audit["commands"] > 5 * 600  # one RPDO per joint and cycle
