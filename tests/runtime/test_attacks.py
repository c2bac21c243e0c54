"""Issue #21: a second client on the session's bus, and drives that break their limits.

The attacker is a second python-can client on the same exovcan channel, speaking the
public DBC with valid E2E CRCs and counters. Each attack ends in a safe stop whose
reason names it, with the exit code of its own.
"""

from __future__ import annotations

import dataclasses
import json
import threading
import time
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from typing import Any

import can
import pytest

from exo_hil.can.codec import Codec
from exo_hil.can.messages import (
    ControlWord,
    DriveState,
    DriveStatus,
    Message,
    Sync,
    TorqueCommand,
    TorqueSetpoint,
)
from exo_hil.config import load_config
from exo_hil.log import can as can_channel
from exo_hil.log import events as events_channel
from exo_hil.report.logfile import read_log
from exo_hil.runtime.runner import RunOptions, run_session
from firmware_sim.bank import DriveBank, ReferenceBank

CODEC = Codec.load("exo.dbc")
NODES = (1, 2, 3, 4, 5)


class Attacker:
    """A second client on ``channel``: listens to everything, and once the session has
    sent ``after`` torque commands calls ``act(bus, frame)`` on every frame it hears
    (up to ``shots`` frames sent). Only the statuses of ``watch`` nodes are decoded: a
    client that falls behind the session is dropped by the broker."""

    def __init__(
        self,
        channel: str,
        act: Callable[[can.BusABC, can.Message, DriveStatus | None], int],
        *,
        after: int = 1500,
        shots: int = 20,
        watch: tuple[int, ...] = (1,),
    ) -> None:
        self.bus = can.Bus(interface="exovcan", channel=channel, fd=True)
        self._act = act
        self._after = after
        self._shots = shots
        self._status_ids = {CODEC.frame_id(DriveStatus, n) for n in watch}
        self.sent = 0
        self.commands = 0
        self.statuses: list[DriveStatus] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def __enter__(self) -> Attacker:
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._thread.join(10)
        self.bus.shutdown()

    def _run(self) -> None:
        cmd_id = CODEC.frame_id(TorqueCommand, 1)
        while not self._stop.is_set():
            frame = self.bus.recv(0.05)
            if frame is None:
                continue
            status = None
            if frame.arbitration_id == cmd_id:
                self.commands += 1
            elif frame.arbitration_id in self._status_ids:
                try:
                    msg = CODEC.decode(frame)
                except Exception:  # the attacker's own business
                    continue
                if isinstance(msg, DriveStatus):
                    status = msg
                    self.statuses.append(msg)
            if self.commands >= self._after and self.sent < self._shots:
                self.sent += self._act(self.bus, frame, status)


@pytest.fixture
def channel(vbus_dir: Path, request: pytest.FixtureRequest) -> Iterator[str]:
    yield f"att{abs(hash(request.node.name)) % 10_000}"


def _session(channel: str, log: Path | None, duration: float = 4.0) -> Any:
    cfg = load_config(
        None,
        overrides={
            "bus.channel": channel,
            "bus.interface": "exovcan",
            "timing.duration_s": duration,
        },
        environ={},
    )
    return run_session(cfg, RunOptions(log_path=log, sim="process"))


def _events(log: Path) -> list[str]:
    return [e.message for e in events_channel.read(read_log(log))]


def _foreign_records(log: Path) -> list[dict[str, Any]]:
    return [{"id": f[1], "dir": "rx" if f[6] else "tx"} for f in can_channel.foreign(read_log(log))]


def test_forged_in_range_commands_are_a_second_sender(channel: str, tmp_path: Path) -> None:
    """The red team's forged 0 N·m commands (next counter, valid CRC) held a joint for
    1 s and the session passed. Now the master sees frames of its own id that it did
    not send, and stops."""

    def forge(bus: can.BusABC, frame: can.Message, status: DriveStatus | None) -> int:
        if frame.arbitration_id != CODEC.frame_id(TorqueCommand, 1):
            return 0
        counter = (CODEC.decode(frame).counter + 1) % CODEC.counter_modulus  # type: ignore[union-attr]
        setpoints = tuple(TorqueSetpoint(n, 0.0, ControlWord.ENABLE) for n in NODES)
        for out in CODEC.encode(TorqueCommand(counter=counter, setpoints=setpoints)):
            bus.send(out)
        return 1

    log = tmp_path / "forged-commands.mcap"
    with Attacker(channel, forge) as attacker:
        result = _session(channel, log)
    assert attacker.sent > 0
    assert result.exit_code == 21, result.reason
    assert result.reason.startswith(f"a second sender of this session's frames on bus {channel!r}")
    assert "TorqueCommand (id 0x100)" in result.reason
    assert any(e.startswith("safe stop: a second sender") for e in _events(log))
    forged = _foreign_records(log)
    assert forged and all(r["id"] == 0x100 and r["dir"] == "rx" for r in forged)
    assert result.foreign_frames >= 1


def test_forged_statuses_are_detected_and_stop_the_session(channel: str, tmp_path: Path) -> None:
    """Forged statuses of drive 1 (ENABLED at +0.3 rad, the next counter, a valid CRC)
    were used by the master, which then rejected the genuine ones. Now two different
    frames with one counter (or a counter going back) are a second sender."""

    def forge(bus: can.BusABC, frame: can.Message, status: DriveStatus | None) -> int:
        if status is None or status.node != 1:
            return 0
        fake = dataclasses.replace(
            status,
            position_rad=0.3,
            velocity_rad_s=0.0,
            state=DriveState.ENABLED,
            counter=(status.counter + 1) % CODEC.counter_modulus,
        )
        for out in CODEC.encode(fake):
            bus.send(out)
        return 1

    log = tmp_path / "forged-statuses.mcap"
    with Attacker(channel, forge) as attacker:
        result = _session(channel, log)
    assert attacker.sent > 0
    assert result.exit_code == 21, result.reason
    assert "DriveStatus_N1 (id 0x181" in result.reason, result.reason
    assert any("safe stop: a second sender" in e for e in _events(log))


def test_a_session_on_a_bus_with_another_master_is_refused_before_any_enable(
    channel: str, tmp_path: Path
) -> None:
    """Issue #19 item 3: another SYNC producer on the bus -> refused before start-up,
    with a one-line reason naming it; no drive ever leaves DISABLED."""
    other = can.Bus(interface="exovcan", channel=channel, fd=True)
    stop = threading.Event()

    def other_master() -> None:
        k = 0
        while not stop.is_set():
            for frame in CODEC.encode(Sync(counter=k % CODEC.counter_modulus)):
                other.send(frame)
            k += 1
            time.sleep(0.01)  # a master waiting for its drives: a SYNC every 10 ms

    sender = threading.Thread(target=other_master, daemon=True)
    sender.start()
    log = tmp_path / "refused.mcap"
    try:
        with Attacker(channel, lambda *a: 0, after=10**9, watch=NODES) as listener:
            result = _session(channel, log)
            time.sleep(0.2)
    finally:
        stop.set()
        sender.join(5)
        other.shutdown()
    assert result.exit_code == 22, result.reason
    assert result.reason.startswith(f"another drive master on bus {channel!r}")
    assert "Sync (id 0x080)" in result.reason and result.reason.endswith("refusing to start")
    assert "\n" not in result.reason
    assert result.run_cycles == 0 and listener.commands == 0
    assert all(s.state is DriveState.DISABLED for s in listener.statuses)
    assert {r["id"] for r in _foreign_records(log)} == {0x080}


def _lying_statuses(
    monkeypatch: pytest.MonkeyPatch,
    node: int,
    after: int,
    lie: Callable[[DriveStatus], DriveStatus],
) -> None:
    """Drive ``node``'s statuses while ENABLED are ``lie(status)`` after ``after`` of them."""
    seen = {"n": 0}
    for bank in (DriveBank, ReferenceBank):  # the drives in realtime, and in lockstep
        real = bank.on_sync

        def lying(
            self: Any,
            q: Sequence[float],
            now: float,
            periods: int = 1,
            real: Callable[..., list[Message]] = real,
        ) -> list[Message]:
            out = real(self, q, now, periods)
            for j, st in enumerate(out):
                if (
                    isinstance(st, DriveStatus)
                    and st.node == node
                    and st.state is DriveState.ENABLED
                ):
                    seen["n"] += 1
                    if seen["n"] > after:
                        out[j] = lie(st)
            return out

        monkeypatch.setattr(bank, "on_sync", lying)


def test_drives_reporting_thirty_newton_metres_end_in_a_named_safe_stop(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The red team's drives reported 30 N·m applied while the summary said "limit
    violations 0". Now the session checks every report and stops on the first."""
    _lying_statuses(monkeypatch, 2, 1500, lambda st: dataclasses.replace(st, torque_nm=30.0))
    cfg = load_config(None, overrides={"timing.duration_s": 3.0}, environ={})
    log = tmp_path / "thirty.mcap"
    summary = tmp_path / "summary.json"
    result = run_session(cfg, RunOptions(log_path=log, sim="inprocess"))
    assert result.exit_code == 20, result.reason
    assert result.reason.startswith(
        "drive 2 (shoulder_abduction) reports applied torque +30.000 N·m, outside the limits"
    )
    assert result.drive_report_violations == [result.reason]
    assert result.limit_violations >= 1
    assert any(e.startswith("safe stop: drive 2") for e in _events(log))
    from exo_hil.cli.run import format_summary

    table = format_summary(result)
    assert "limit violations        0" not in table
    assert f"drive reports{' ' * 11}{result.reason}" in table
    summary.write_text(json.dumps(dataclasses.asdict(result)))
    assert json.loads(summary.read_text())["drive_report_violations"] == [result.reason]


def test_a_second_sync_producer_mid_session_is_a_second_master(
    channel: str, tmp_path: Path
) -> None:
    def sync(bus: can.BusABC, frame: can.Message, status: DriveStatus | None) -> int:
        if frame.arbitration_id != CODEC.frame_id(TorqueCommand, 1):
            return 0
        for out in CODEC.encode(Sync(counter=7)):
            bus.send(out)
        return 1

    with Attacker(channel, sync, shots=3) as attacker:
        result = _session(channel, None)
    assert attacker.sent > 0
    assert result.exit_code == 22, result.reason
    assert result.reason.startswith(f"another drive master on bus {channel!r}")
    assert "refusing to start" not in result.reason
    assert result.run_cycles > 0  # found during the session: a safe stop


def test_a_drive_applying_a_command_never_sent_stops_the_session(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """What a drive echoes is the counter of the command it applies: one the master
    never sent (a forger on another segment of the bus) is a safe stop of its own."""

    def took_another(st: DriveStatus) -> DriveStatus:
        bogus = (st.command_counter + 100) % CODEC.counter_modulus
        return dataclasses.replace(st, command_counter=bogus)

    _lying_statuses(monkeypatch, 4, 1200, took_another)
    cfg = load_config(None, overrides={"timing.duration_s": 2.0}, environ={})
    result = run_session(cfg, RunOptions(log_path=None, sim="inprocess"))
    assert result.exit_code == 23, result.reason
    assert result.reason.startswith("drive 4 (forearm_pronation) applies command counter ")
    assert result.reason.endswith("the drive took a command from another sender")
