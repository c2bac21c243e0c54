"""The virtual exoskeleton across processes: exovcan, the CLI, realtime clock."""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path

import can
import pytest
from click.testing import CliRunner

from exo_hil.can import open_bus, vbus
from exo_hil.can.codec import Codec
from exo_hil.can.messages import (
    ControlWord,
    DriveState,
    DriveStatus,
    Emergency,
    FaultBits,
    Heartbeat,
    Param,
    ParamResponse,
)
from exo_hil.config.schema import Config
from exo_hil.keys import installation_key
from exo_hil.runtime.exoskeleton_spec import exoskeleton_spec
from firmware_sim.exoskeleton import VirtualExoskeleton

from .conftest import Master, make_config

pytestmark = pytest.mark.timeout(60)
CW = ControlWord
NODES = (1, 2, 3, 4, 5)
ARM = (0.3, 0.3, 0.3, 0.0, 0.0)


def _until(cond: Callable[[], bool], step: Callable[[], object], timeout_s: float = 10.0) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        step()
        if cond():
            return True
    return False


def _gone(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().split(")")[-1].split()[0] in ("Z", "X")
    except FileNotFoundError:
        return True


@pytest.fixture
def vdir(monkeypatch: pytest.MonkeyPatch) -> Iterator[Path]:
    """An isolated exovcan rendezvous directory; reaps the broker it started."""
    d = Path(tempfile.mkdtemp(prefix="exofw-", dir="/tmp"))
    monkeypatch.setenv("EXOHIL_VBUS_DIR", str(d))
    monkeypatch.setenv("EXOHIL_VBUS_GRACE_S", "0.3")
    yield d
    pid = vbus.broker_pid(d)
    if pid and pid > 0:
        deadline = time.monotonic() + 10
        while not _gone(pid) and time.monotonic() < deadline:
            time.sleep(0.05)
        if not _gone(pid):
            os.kill(pid, signal.SIGTERM)
    shutil.rmtree(d, ignore_errors=True)


def of(msgs, kind):  # type: ignore[no-untyped-def]
    return [m for m in msgs if isinstance(m, kind)]


def _session(master: Master, step: Callable[[], object]) -> None:
    """Enable, run cycles, read a param, then stop commanding until the watchdog trips."""
    assert _until(lambda: len(of(master.received, Heartbeat)) >= 5, step)
    if master.sealer is not None:  # drives with the installation key: a session first
        master.start_session(step)
    master.command(CW.READY)
    for k in range(20):
        master.command(CW.ENABLE, ARM)
        master.sync()
        n = 5 * (k + 1)
        assert _until(lambda n=n: len(of(master.received, DriveStatus)) >= n, step)  # type: ignore[misc]
    assert of(master.received, DriveStatus)[-1].state is DriveState.ENABLED
    master.param(4, Param.VELOCITY_LIMIT_RAD_S)
    assert _until(lambda: bool(of(master.received, ParamResponse)), step)
    assert of(master.received, ParamResponse)[0].value == pytest.approx(6.0)
    for k in range(30):
        master.sync()
        n = 5 * (21 + k)
        assert _until(lambda n=n: len(of(master.received, DriveStatus)) >= n, step)  # type: ignore[misc]
    ems = of(master.received, Emergency)
    assert sorted(e.node for e in ems) == list(NODES)
    assert all(e.faults == FaultBits.WATCHDOG for e in ems)


def test_exovcan_in_process(vdir: Path, codec: Codec) -> None:
    mbus = open_bus("fw", "exovcan", fd=True)
    ebus = open_bus("fw", "exovcan", fd=True)
    try:
        master = Master(mbus, codec, NODES)
        exo = VirtualExoskeleton(ebus, codec, exoskeleton_spec(make_config()), seed=2)
        try:

            def step() -> None:
                exo.poll(0.002)
                master.collect(0.002)

            _session(master, step)
        finally:
            exo.close()
    finally:
        mbus.shutdown()
        ebus.shutdown()


def test_cli_process_exovcan_sigterm(vdir: Path, codec: Codec, tmp_path: Path) -> None:
    log = tmp_path / "fw.log"
    mbus = open_bus("fwp", "exovcan", fd=True)  # first, so it sees the boot heartbeats
    code = "from exo_hil.cli.main import main; main()"
    with open(log, "wb") as out:
        proc = subprocess.Popen(
            [
                sys.executable,
                "-c",
                code,
                "-v",
                "firmware",
                "--bus",
                "fwp",
                "--interface",
                "exovcan",
                "--seed",
                "3",
            ],
            stdin=subprocess.DEVNULL,
            stdout=out,
            stderr=out,
            env=dict(os.environ),
        )
    try:
        master = Master(mbus, codec, NODES, key=installation_key(create=True))
        _session(master, lambda: master.collect(0.01))
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(timeout=20) == 0, log.read_text()
        assert "bus fwp closed" in log.read_text()
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        mbus.shutdown()


def test_cli_refuses_defect_without_env(monkeypatch: pytest.MonkeyPatch) -> None:
    from exo_hil.cli.main import cli

    monkeypatch.delenv("EXOHIL_ALLOW_DEFECTS", raising=False)
    result = CliRunner().invoke(
        cli, ["firmware", "--bus", "fw-cli", "--interface", "virtual", "--defect", "watchdog_off"]
    )
    assert result.exit_code == 2
    assert result.stderr.strip().splitlines() == [
        "exo-hil: error: defect injection (watchdog_off) refused: set EXOHIL_ALLOW_DEFECTS=1 "
        "to break safety functions on purpose"
    ]


class FakeClock:
    def __init__(self) -> None:
        self.t = 100.0

    def __call__(self) -> float:
        return self.t


@contextmanager
def _rig(
    codec: Codec, channel: str, *, clock: str = "realtime", cfg: Config | None = None
) -> Iterator[tuple[Master, VirtualExoskeleton, FakeClock, can.BusABC]]:
    """A test master, the virtual drives on a fake wall clock, and a third bus member
    (for foreign traffic), all on one python-can ``virtual`` channel."""
    buses = [
        can.Bus(interface="virtual", channel=channel, protocol=can.CanProtocol.CAN_FD)
        for _ in range(3)
    ]
    fake = FakeClock()
    try:
        exo = VirtualExoskeleton(
            buses[1], codec, exoskeleton_spec(cfg or make_config()), clock=clock, time_source=fake
        )
        try:
            yield Master(buses[0], codec, NODES), exo, fake, buses[2]
        finally:
            exo.close()
    finally:
        for bus in buses:
            bus.shutdown()


def test_realtime_physics_runs_and_watchdog_meets_stalled_controller(codec: Codec) -> None:
    with _rig(codec, "fw-rt") as (master, exo, clock, _):
        master.command(CW.READY)
        master.command(CW.ENABLE, ARM)
        exo.poll(0.0)
        for _ in range(10):  # 10 ms of commands and SYNCs
            clock.t += 0.001
            master.command(CW.ENABLE, ARM)
            master.sync()
            exo.poll(0.0)
        assert exo.ticks == 10
        master.collect()
        clock.t += 0.030  # the controller stalls: no SYNC, no command
        exo.poll(0.0)
        # the physics went on: alone from 1.5 T after the last SYNC, one period per T
        assert exo.ticks == 39
        got = master.collect()
        assert {e.node for e in of(got, Emergency)} == set(NODES)
        sts = of(got, DriveStatus)  # reported at once, without a SYNC
        assert {s.node for s in sts} == set(NODES)
        assert all(s.faults == FaultBits.WATCHDOG for s in sts)


def test_realtime_physics_is_phase_locked_to_sync(codec: Codec) -> None:
    # A realtime drive set fed SYNCs with ±0.2 T of jitter integrates exactly the
    # periods a lockstep one does: the transport delay stays one sample (no 1-2 sample
    # wobble from a physics clock that runs out of phase with the master's SYNCs).
    def drive(clock: str) -> list[float]:
        with _rig(codec, f"fw-lock-{clock}", clock=clock) as (master, exo, fake, _):
            master.command(CW.READY)
            master.command(CW.ENABLE, ARM)
            exo.poll(0.0)
            for k in range(200):
                fake.t = 100.0005 + 0.001 * k + 0.0002 * (-1) ** k
                torque = 0.5 * ((k // 20) % 2)
                master.command(CW.ENABLE, (torque + 0.3, 0.3, 0.3, 0.0, 0.0))
                master.sync()
                exo.poll(0.0)
            assert exo.ticks == 200
            return exo.q

    assert drive("realtime") == drive("lockstep")


def test_velocity_after_a_realtime_sync_loss_is_differenced_over_the_time_elapsed(
    codec: Codec,
) -> None:
    # A master that stalls for a few periods: the physics runs on alone, and the next
    # SYNC's velocity is Δp over those periods -- not Δp / T, several times too fast,
    # which fed the adaptive controller a spike it took for a change of plant.
    cfg = make_config(**{"drives.velocity_filter_hz": 0.0})
    with _rig(codec, "fw-stall", cfg=cfg) as (master, exo, fake, _):
        master.command(CW.READY)
        master.command(CW.ENABLE, (1.0, 1.0, 1.0, 0.2, 0.2))
        exo.poll(0.0)
        t = 100.0005

        def cycle(dt: float) -> float:
            nonlocal t
            t += dt
            fake.t = t
            master.command(CW.ENABLE, (1.0, 1.0, 1.0, 0.2, 0.2))
            master.sync()
            exo.poll(0.0)
            sts = [m for m in master.collect() if isinstance(m, DriveStatus)]
            return next(s.velocity_rad_s for s in sts if s.node == 1)

        for _ in range(300):  # the arm accelerates under a steady torque
            cycle(0.001)
        before = cycle(0.001)
        ticks = exo.ticks
        after = cycle(0.0045)  # 4.5 T late: 4 periods ran alone before this SYNC
        assert exo.ticks - ticks == 5  # the 4 alone and the one this SYNC starts
        true = exo.dq[0]
        assert abs(before) > 0.05
        assert abs(after - before) < 0.2 * abs(before)  # no 4x spike
        assert abs(after - true) < 0.2 * abs(true)


def test_a_flood_of_frames_does_not_hold_the_realtime_physics(codec: Codec) -> None:
    """A babbling node: while the drives work through a burst of foreign frames, their
    periods (and with them the command watchdog) still run on the wall clock."""
    with _rig(codec, "fw-flood") as (master, exo, clock, flooder):
        master.command(CW.READY)
        master.command(CW.ENABLE, ARM)
        master.sync()
        exo.poll(0.0)
        start = exo.ticks
        for _ in range(2000):
            flooder.send(can.Message(arbitration_id=0x7F0, is_extended_id=False, data=bytes(8)))
        seen: list[int] = []
        handle = exo._handle

        def timed_handle(frame: can.Message) -> None:
            clock.t += 20e-6  # each foreign frame costs the drives 20 µs: 40 ms in all
            seen.append(exo.ticks)
            handle(frame)

        exo._handle = timed_handle  # type: ignore[method-assign]
        exo.poll(0.0)
        # the periods ran during the burst, not only after it; the watchdog met it
        assert max(seen[:1900]) - start >= 30
        assert all(d.faults & FaultBits.WATCHDOG for d in exo.drives)
