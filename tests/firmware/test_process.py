"""The virtual exoskeleton across processes: exovcan, the CLI, realtime clock."""

from __future__ import annotations

import itertools
import os
import re
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path

import can
import pytest
from click.testing import CliRunner
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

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
        # the physics went on: alone from 2 T after the last SYNC, one period per T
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


_STEADY = (1.0, 1.0, 1.0, 0.2, 0.2)  # N·m: the arm accelerates under it


def _sync_loss(
    codec: Codec, channel: str, cfg: Config, after: int
) -> tuple[float, list[float], int, float]:
    """300 cycles under a steady torque, then a master silent for 4.5 T (the physics
    runs on alone), then ``after`` SYNCs (the first 0.5 T after the silence). Returns
    drive 1's reported velocity before the silence and at each SYNC after it, the
    periods the physics ran from the last SYNC before to the first after, and the
    true velocity then. Every status must be fault-free."""
    with _rig(codec, channel, cfg=cfg) as (master, exo, fake, _):
        master.command(CW.READY)
        master.command(CW.ENABLE, _STEADY)
        exo.poll(0.0)
        t = 100.0005

        def cycle(dt: float) -> float:
            nonlocal t
            t += dt
            fake.t = t
            master.command(CW.ENABLE, _STEADY)
            master.sync()
            exo.poll(0.0)
            sts = [m for m in master.collect() if isinstance(m, DriveStatus)]
            assert not any(s.faults for s in sts)
            return next(s.velocity_rad_s for s in sts if s.node == 1)

        for _ in range(300):
            cycle(0.001)
        before = cycle(0.001)
        ticks = exo.ticks
        for _ in range(4):  # no SYNC: the drives wake on their own each period
            t += 0.001
            fake.t = t
            exo.poll(0.0)
        first = cycle(0.0005)  # 4.5 T late: 3 periods ran alone before this SYNC
        ran, true = exo.ticks - ticks, exo.dq[0]
        return before, [first] + [cycle(0.001) for _ in range(after - 1)], ran, true


def test_velocity_after_a_realtime_sync_loss_is_differenced_over_the_time_elapsed(
    codec: Codec,
) -> None:
    # A master that stalls for a few periods: the physics runs on alone, and the next
    # SYNC's velocity is Δp over those periods -- not Δp / T, several times too fast,
    # which fed the adaptive controller a spike it took for a change of plant.
    cfg = make_config(**{"drives.velocity_filter_hz": 0.0})
    before, (after,), ran, true = _sync_loss(codec, "fw-stall", cfg, 1)
    # alone from 2 T after the last SYNC (at 2, 3, 4 T), and the one this SYNC starts:
    # 4, as many as the master's clock counts (a cycle 3.5 T late skips 3 slots)
    assert ran == 4
    assert abs(before) > 0.05
    assert abs(after - before) < 0.2 * abs(before)  # no 4x spike
    assert abs(after - true) < 0.2 * abs(true)


@pytest.mark.parametrize("latency", [1, 2])
def test_no_speed_spike_after_a_sync_loss_with_encoder_latency(codec: Codec, latency: int) -> None:
    # The same stall with an encoder that reports `latency` samples late (arm8 ships 1):
    # on none of the SYNCs after it may the velocity jump (the delayed positions were
    # differenced over the newest gap: 4x on the sample after the stall, which made the
    # light joints of arm8 fault OVER_SPEED after a stalled realtime master).
    cfg = make_config(
        **{"drives.velocity_filter_hz": 0.0, "drives.encoder_latency_samples": latency}
    )
    before, after, _, _ = _sync_loss(codec, f"fw-stall-lat{latency}", cfg, latency + 3)
    assert abs(before) > 0.05
    for v in after:
        assert abs(v - before) < 0.25 * abs(before), (before, after)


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


def _master_slots(delays: list[float], period: float) -> list[tuple[float, int]]:
    """(send time, log slot) of each cycle of a realtime master whose cycle k starts
    ``delays[k]`` periods after its slot's deadline, by the rule of
    :class:`~exo_hil.runtime.clock.RealtimeClock`: later than a period is an overrun,
    whose whole periods are skipped (and count in the log's time)."""
    out, skipped = [], 0
    for k, late in enumerate(delays):
        if late > 1.0:
            lost = int(late)
            skipped += lost
            late -= lost
        slot = k + skipped
        out.append(((slot + late) * period, slot))
    return out


_steps_channel = itertools.count()


@settings(max_examples=30, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    delays=st.lists(st.one_of(st.floats(0.0, 0.99), st.floats(1.0, 4.5)), min_size=30, max_size=60),
    stalls=st.lists(st.integers(0, 2), min_size=60, max_size=60),
)
def test_realtime_drives_take_no_more_slew_steps_than_the_master_logs_periods(
    codec: Codec, delays: list[float], stalls: list[int]
) -> None:
    """Whatever the master's lateness (on time, late by less than a period, overruns)
    and however the drives' own process is held up (SYNCs waiting for it), the applied
    torque of two consecutive statuses differs by at most the rate limit times the
    periods the master's log puts between them: what the report's audit and the
    session's own check hold the drives to. (With the physics alone from 1.5 T after a
    SYNC, a SYNC 1.6 T late came after an extra step; with the physics periods that
    fell due run before the SYNCs that waited, a held-up drive process took steps no
    period was logged for.)"""
    period = 0.001
    with _rig(codec, f"fw-steps-{next(_steps_channel)}") as (master, exo, fake, _):
        start = fake.t
        master.command(CW.READY)
        master.command(CW.ENABLE, ARM)
        exo.poll(0.0)
        step = [d.settings.rate_limit_nm_s * period for d in exo.drives]
        slots = _master_slots(delays, period)
        statuses: list[list[float]] = [[] for _ in NODES]
        polled = start
        behind = 0  # SYNCs waiting for the drives' process
        for k, (sent, _slot) in enumerate(slots):
            # the drives wake on their own every half period until this SYNC is sent,
            # unless their process is held up
            while polled + period / 2 < sent and not behind:
                polled += period / 2
                fake.t = start + polled
                exo.poll(0.0)
            sign = 1.0 if (k // 7) % 2 else -1.0  # a target it slews towards at the limit
            fake.t = start + sent
            master.command(CW.ENABLE, tuple(sign * 0.3 for _ in NODES))
            master.sync()
            behind += 1
            if behind > stalls[k]:  # the drives handle what waited, a little later
                polled = sent + 0.1 * period
                fake.t = start + polled
                exo.poll(0.0)
                behind = 0
            for msg in master.collect():
                if isinstance(msg, DriveStatus):
                    statuses[NODES.index(msg.node)].append(msg.torque_nm)
        fake.t = start + slots[-1][0] + 0.1 * period
        exo.poll(0.0)
        for msg in master.collect():
            if isinstance(msg, DriveStatus):
                statuses[NODES.index(msg.node)].append(msg.torque_nm)
        assert all(d.state is DriveState.ENABLED for d in exo.drives)  # no watchdog here
        log_slots = [slot for _sent, slot in slots]
        for i, got in enumerate(statuses):
            assert len(got) == len(slots)  # one status a SYNC, nothing else
            for k in range(1, len(got)):
                gap = log_slots[k] - log_slots[k - 1]
                assert abs(got[k] - got[k - 1]) <= step[i] * gap + 1e-9, (i, k, gap)


def test_a_held_up_drive_process_still_meets_a_silent_master_with_its_watchdog(
    codec: Codec,
) -> None:
    """The frames that waited for the drives' process run before the physics periods
    that fell due, but the watchdogs look at the time first: a master silent for longer
    than the timeout is not excused by the command it sends once it is back (a command
    counts from the drives' time of their last period, not from when it is read)."""
    with _rig(codec, "fw-held-up") as (master, exo, fake, _):
        master.command(CW.READY)
        master.command(CW.ENABLE, ARM)
        master.sync()
        exo.poll(0.0)
        timeout = exo.drives[0].settings.watchdog_timeout_s
        fake.t += timeout + 0.005  # both processes held up; the master speaks first
        master.command(CW.ENABLE, ARM)
        master.sync()
        exo.poll(0.0)
        assert all(d.faults & FaultBits.WATCHDOG for d in exo.drives)


def test_a_fault_found_in_a_burst_of_late_periods_is_reported_once_they_have_run(
    codec: Codec,
) -> None:
    """Both processes held up 30 ms: the drives, back, run the 28 periods that fell due
    at once; their watchdog trips inside that burst and they ramp towards zero. The
    fault is reported after the burst, with the torque it ended on: a status from
    inside it would reach the master in the same period as the next SYNC's, many slew
    steps apart (what the report's audit read as a rate violation)."""
    cfg = make_config(**{"drives.stop_mode": "ss1"})
    with _rig(codec, "fw-burst", cfg=cfg) as (master, exo, fake, _):
        master.command(CW.READY)
        master.command(CW.ENABLE, ARM)
        for _ in range(30):  # the torque ramps up to ARM and holds
            fake.t += 0.001
            master.command(CW.ENABLE, ARM)
            master.sync()
            exo.poll(0.0)
        master.collect()
        step = exo.drives[0].settings.rate_limit_nm_s * 0.001
        fake.t += 0.030
        exo.poll(0.0)  # the burst: watchdog, then the ramp
        master.sync()  # the master is back in the same period
        exo.poll(0.0)
        sts = [m for m in master.collect() if isinstance(m, DriveStatus) and m.node == 1]
        assert len(sts) == 2, sts  # the burst's report, then the SYNC's
        assert sts[0].faults & FaultBits.WATCHDOG
        assert abs(sts[0].torque_nm) < 0.3 - 3 * step  # the ramp ran in the burst
        assert abs(sts[1].torque_nm - sts[0].torque_nm) <= step + 1e-9


@contextmanager
def _real_clock_rig(codec: Codec, channel: str) -> Iterator[tuple[Master, VirtualExoskeleton]]:
    """A test master and realtime virtual drives on the real clock (time.monotonic),
    on one python-can ``virtual`` channel (which stamps every frame it carries)."""
    buses = [
        can.Bus(interface="virtual", channel=channel, protocol=can.CanProtocol.CAN_FD)
        for _ in range(2)
    ]
    try:
        exo = VirtualExoskeleton(buses[1], codec, exoskeleton_spec(make_config()), clock="realtime")
        try:
            yield Master(buses[0], codec, NODES), exo
        finally:
            exo.close()
    finally:
        for bus in buses:
            bus.shutdown()


def _enabled_for_a_while(master: Master, exo: VirtualExoskeleton) -> None:
    master.command(CW.READY)
    master.command(CW.ENABLE, ARM)
    for _ in range(5):
        master.command(CW.ENABLE, ARM)
        master.sync()
        exo.poll(0.0)
        time.sleep(0.001)
    assert all(d.state is DriveState.ENABLED for d in exo.drives)


def test_a_held_up_drive_process_counts_the_commands_that_waited_from_their_arrival(
    codec: Codec,
) -> None:
    """The drives' process is held up 40 ms (twice the watchdog's timeout) while their
    master sends a command and a SYNC every period: the commands came on time, and a
    drive on its own processor would never have faulted. Read late, they count from
    their bus timestamps: no watchdog fault (it once safe-stopped realtime sessions
    whose master was never late)."""
    with _real_clock_rig(codec, "fw-held-drives") as (master, exo):
        _enabled_for_a_while(master, exo)
        end = time.monotonic() + 0.040
        while time.monotonic() < end:  # the drives do not run meanwhile
            master.command(CW.ENABLE, ARM)
            master.sync()
            time.sleep(0.001)
        exo.poll(0.0)
        assert all(d.state is DriveState.ENABLED for d in exo.drives), [
            (d.state, d.faults) for d in exo.drives
        ]


def test_a_drive_process_held_up_after_its_last_receive_does_not_trip_on_its_master(
    codec: Codec,
) -> None:
    """The drives' process finds the bus empty, then is held up 40 ms before it reads
    its clock, while its master sends a command and a SYNC every period: the periods
    that fell due run only up to when the bus was last found empty, and the commands
    that waited count from their arrival, so no watchdog fault. (Run up to the clock
    read after the stall, the periods judged the watchdog before those commands were
    read: an arm8 realtime session safe-stopped with its master never late.)"""
    with _real_clock_rig(codec, "fw-held-after-recv") as (master, exo):
        _enabled_for_a_while(master, exo)
        receive = exo._recv_batch
        held = [True]

        def held_up_once(timeout: float | None) -> list[can.Message]:
            frames = receive(timeout)
            if not frames and held[0]:
                held[0] = False
                end = time.monotonic() + 0.040
                while time.monotonic() < end:  # this process is not running meanwhile
                    master.command(CW.ENABLE, ARM)
                    master.sync()
                    time.sleep(0.001)
            return frames

        exo._recv_batch = held_up_once
        exo.poll(0.0)
        assert not held[0]  # the stall happened after the bus was found empty
        exo.poll(0.0)  # the frames that waited
        assert all(d.state is DriveState.ENABLED for d in exo.drives), [
            (d.state, d.faults) for d in exo.drives
        ]
        assert all(d.commands >= 10 for d in exo.drives)  # what waited was read


def test_a_silent_master_trips_the_watchdog_though_the_drive_process_was_held_up_too(
    codec: Codec,
) -> None:
    """Both held up 40 ms (a stall of the whole machine): the master is silent, then
    sends once it is back; the drives read that command first, but the silence it ends
    is judged at its arrival: a watchdog fault, as on a drive of its own."""
    with _real_clock_rig(codec, "fw-held-both") as (master, exo):
        _enabled_for_a_while(master, exo)
        time.sleep(0.040)
        master.command(CW.ENABLE, ARM)
        master.sync()
        exo.poll(0.0)
        assert all(d.faults & FaultBits.WATCHDOG for d in exo.drives)


_TRIP = re.compile(
    r"drive (\d+): command watchdog tripped at [\d.]+ s \(wall clock [\d.]+\): no valid command "
    r"for ([\d.]+) ms \(timeout ([\d.]+) ms; the last one arrived at [\d.]+ s\); frames waited "
    r"up to ([\d.]+) ms for this process"
)


def _trips(caplog: pytest.LogCaptureFixture) -> dict[int, tuple[float, float, float]]:
    """drive -> (silence, timeout, longest wait) [ms], from the drives' warnings."""
    out = {}
    for rec in caplog.records:
        m = _TRIP.search(rec.getMessage())
        if m and rec.name == "firmware_sim.exoskeleton":
            out[int(m[1])] = (float(m[2]), float(m[3]), float(m[4]))
    return out


def _trip_messages(caplog: pytest.LogCaptureFixture) -> list[str]:
    """The drives' trip warnings, whole."""
    return [r.getMessage() for r in caplog.records if _TRIP.search(r.getMessage())]


_VERDICT = re.compile(
    r"for this process in the last 1-2 s: (the master was silent \(this process was held up|"
    r"this process was itself held up) ([\d.]+) ms of that silence"
)


def _held_ms(message: str, verdict: str) -> float:
    """How long a trip's warning says the drives' process was held up of the silence,
    after checking its verdict (``verdict``: words of it)."""
    m = _VERDICT.search(message)
    assert m is not None and verdict in m[1], message
    return float(m[2])


def _command_then_trips(
    master: Master, exo: VirtualExoskeleton, caplog: pytest.LogCaptureFixture
) -> dict[int, tuple[float, float, float]]:
    """After a silence: one command and SYNC, the drives' poll that judges the
    silence, and their trip warnings (every drive must have told one)."""
    caplog.set_level("WARNING", logger="firmware_sim.exoskeleton")
    master.command(CW.ENABLE, ARM)
    master.sync()
    exo.poll(0.0)
    trips = _trips(caplog)
    assert set(trips) == set(NODES), caplog.text
    return trips


def test_a_watchdog_trip_says_the_master_was_silent_and_this_process_was_not_held_up(
    codec: Codec, caplog: pytest.LogCaptureFixture
) -> None:
    """A realtime trip is explained where it happens, on the drives' side: the silence
    it judged and the longest a frame waited for this process (a few ms at most here:
    the master alone was silent)."""
    with _real_clock_rig(codec, "fw-trip-says") as (master, exo):
        _enabled_for_a_while(master, exo)
        time.sleep(0.040)
        trips = _command_then_trips(master, exo, caplog)
    for silence, timeout, waited in trips.values():
        assert timeout == 20.0
        assert silence >= 40.0
        assert waited < silence / 2  # the frames were read as they came
    told = _trip_messages(caplog)
    assert told and all(_held_ms(m, "the master was silent") < 10.0 for m in told), told


def test_under_the_duty_guard_a_trip_says_how_busy_this_process_was(
    codec: Codec, caplog: pytest.LogCaptureFixture
) -> None:
    """Realtime under SCHED_FIFO: the warning adds this process's busiest window of the
    last second, so a trip at the kernel's realtime share (the kernel stopped it) is
    told apart from one under the guard's limit (a host's stall)."""
    from exo_hil.can.vbus.spin import DutyGuard, guard_duty

    guard = DutyGuard(0.85, clock=lambda: 0.0, cpu_clock=lambda: 0.0)
    guard._recent = [0.42, 0.83, 0.61]
    previous = guard_duty(guard)
    try:
        with _real_clock_rig(codec, "fw-trip-duty") as (master, exo):
            _enabled_for_a_while(master, exo)
            time.sleep(0.040)
            _command_then_trips(master, exo, caplog)
    finally:
        guard_duty(previous)
    told = _trip_messages(caplog)
    assert told and all(
        m.endswith(
            "; this process on the processor at most 83% of any 50 ms in the last second "
            "(its spins held under 85%)"
        )
        for m in told
    ), told


def test_a_watchdog_trip_says_when_frames_waited_for_the_drives_process(
    codec: Codec, caplog: pytest.LogCaptureFixture
) -> None:
    """The drives' process is held up while its master sends for 30 ms, then falls
    silent for 30 ms (a real trip): the warning's longest wait shows this process was
    held up too, by as long as the whole stall."""
    with _real_clock_rig(codec, "fw-trip-held") as (master, exo):
        _enabled_for_a_while(master, exo)
        end = time.monotonic() + 0.030
        while time.monotonic() < end:
            master.command(CW.ENABLE, ARM)
            master.sync()
            time.sleep(0.001)
        time.sleep(0.030)
        trips = _command_then_trips(master, exo, caplog)
    for silence, _, waited in trips.values():
        assert 25.0 <= silence < 50.0  # the silence after the commands, not the stall
        assert waited >= 55.0  # the first frames of the stall waited through all of it
    told = _trip_messages(caplog)
    # the last SYNC of the stall waited through the master's silence too
    assert told and all(20.0 <= _held_ms(m, "itself held up") < 60.0 for m in told), told


def test_a_watchdog_trip_says_this_process_was_held_up_while_its_master_waited(
    codec: Codec, caplog: pytest.LogCaptureFixture
) -> None:
    """A session's master sends a command and a SYNC, then waits for the statuses; the
    drives' process is held up 40 ms before it reads them (a SIGSTOP, a host's stall).
    The trip is real (no command for 40 ms), and its warning says whose it was: this
    process was held up through the silence."""
    caplog.set_level("WARNING", logger="firmware_sim.exoskeleton")
    with _real_clock_rig(codec, "fw-trip-ours") as (master, exo):
        _enabled_for_a_while(master, exo)
        master.command(CW.ENABLE, ARM)
        master.sync()
        time.sleep(0.040)  # the drives' process is stopped; the master waits for them
        exo.poll(0.0)
        assert all(d.faults & FaultBits.WATCHDOG for d in exo.drives)
    trips = _trips(caplog)
    assert set(trips) == set(NODES), caplog.text
    told = _trip_messages(caplog)
    assert all(35.0 <= _held_ms(m, "itself held up") < 100.0 for m in told), told


def test_lockstep_drives_say_nothing_of_a_watchdog_trip(
    codec: Codec, caplog: pytest.LogCaptureFixture
) -> None:
    """In lockstep the drives' clock is the master's SYNCs: a trip is the master's log's
    own to explain (its cycles are the drives' time), and nothing is told."""
    with _rig(codec, "fw-trip-lockstep", clock="lockstep") as (master, exo, _, _):
        master.command(CW.READY)
        master.command(CW.ENABLE, ARM)
        with caplog.at_level("WARNING", logger="firmware_sim.exoskeleton"):
            for _ in range(30):  # SYNCs and no command: 30 ms of silence
                master.sync()
                exo.poll(0.0)
        assert all(d.faults & FaultBits.WATCHDOG for d in exo.drives)
    assert not _trips(caplog) and "watchdog" not in caplog.text


def test_the_time_before_the_serving_loop_runs_no_period_late(
    codec: Codec, caplog: pytest.LogCaptureFixture, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Realtime drives built, then 200 ms before they serve (their process locking its
    memory): the physics starts with the serving, with no burst of late periods and no
    warning of one; polled without run(), the same 200 ms are late periods (the check
    can fail)."""
    for served in (True, False):
        caplog.clear()
        with _rig(codec, f"fw-serve-{served}") as (_, exo, fake, _):
            fake.t += 0.200
            with caplog.at_level("WARNING", logger="firmware_sim.exoskeleton"):
                if served:
                    stop = threading.Event()
                    poll = exo.poll

                    def once(timeout_s: float = 0.0, poll=poll, stop=stop) -> int:  # type: ignore[no-untyped-def]
                        stop.set()
                        return poll(0.0)

                    monkeypatch.setattr(exo, "poll", once)
                    exo.run(stop)
                else:
                    exo.poll(0.0)
            late = [r for r in caplog.records if "periods late" in r.getMessage()]
            if served:
                assert exo.ticks == 0 and not late, caplog.text
            else:
                assert exo.ticks > 0 and late
