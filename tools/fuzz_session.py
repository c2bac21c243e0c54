#!/usr/bin/env python3
"""Fuzz an enabled HIL session with random and adversarial CAN frames.

``exo-hil firmware`` (lockstep) and ``exo-hil run --sim none`` run as processes on an
isolated exovcan directory; a third client on the same channel injects ``--per-sync``
frames after every SYNC it sees (a few kHz), drawn from hypothesis strategies over ids,
DLCs and payloads plus valid-looking frames with broken E2E (flipped CRC, another
data id, a wrong DLC, a re-sealed out-of-range value). Every injected frame fails the
shared codec's checks (frames that would decode are re-sealed wrong), so the number
each drive must reject is known exactly.

Afterwards: both processes alive or exited cleanly, zero limit violations in the
session log, each drive's ``Param.REJECT_COUNT`` equal to the frames addressed to it.

    .venv/bin/python tools/fuzz_session.py --frames 8000 --seed 1 [--json out.json]
"""

from __future__ import annotations

import argparse
import json
import os
import random
import sys
import threading
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import can
from hypothesis import HealthCheck, given, seed, settings
from hypothesis import strategies as st

from exo_hil.can.bus import open_bus
from exo_hil.can.codec import Codec
from exo_hil.can.messages import (
    ControlWord,
    EStop,
    Param,
    ParamRequest,
    StopReason,
    Sync,
    TorqueCommand,
    TorqueSetpoint,
)
from exo_hil.conformance import frames as ff
from exo_hil.conformance.harness import Harness
from exo_hil.conformance.procs import exo_hil_cmd, short_vbus_dir, spawn, stop
from exo_hil.errors import FrameError
from exo_hil.keys import installation_key

CHANNEL = "vcan0"
NODES = (1, 2, 3, 4, 5)
#: ids worth hitting often: every DBC id and its neighbours
_HOT = (0x000, 0x080, 0x100, 0x101, *range(0x181, 0x186), *range(0x601, 0x606), 0x7FF)


def random_frames(codec: Codec) -> st.SearchStrategy[can.Message]:
    """Arbitrary 11-bit data frames: any id, any valid FD size, any payload."""
    sizes = ff.FD_SIZES if codec.is_fd else tuple(range(9))
    return st.builds(
        lambda fid, n, payload, fd: can.Message(
            arbitration_id=fid,
            is_extended_id=False,
            data=payload[:n].ljust(n, b"\x00"),
            is_fd=fd,
            bitrate_switch=fd,
        ),
        st.one_of(st.sampled_from(_HOT), st.integers(0, 0x7FF)),
        st.sampled_from(sizes),
        st.binary(max_size=64),
        st.booleans() if codec.is_fd else st.just(False),
    )


def _valid(codec: Codec, draw: Any) -> can.Message:
    kind = draw(st.sampled_from(("cmd", "param", "estop", "sync")))
    ctr = draw(st.integers(0, codec.counter_modulus - 1))
    if kind == "cmd":
        sps = tuple(
            TorqueSetpoint(n, draw(st.floats(-30, 30)), draw(st.sampled_from(list(ControlWord))))
            for n in NODES
        )
        return codec.encode(TorqueCommand(ctr, sps))[0]
    if kind == "param":
        return codec.encode(
            ParamRequest(
                draw(st.sampled_from(NODES)),
                draw(st.sampled_from(list(Param))),
                draw(st.booleans()),
                draw(st.floats(-1e3, 1e3)),
                ctr,
            )
        )[0]
    if kind == "estop":
        return codec.encode(EStop(draw(st.sampled_from(list(StopReason))), ctr))[0]
    return codec.encode(Sync(ctr))[0]


def adversarial_frames(codec: Codec) -> st.SearchStrategy[can.Message]:
    """Valid-looking frames (right ids, layouts and counters) with broken E2E or values."""

    @st.composite
    def build(draw: Any) -> can.Message:
        frame = _valid(codec, draw)
        how = draw(st.sampled_from(("crc", "data_id", "dlc_short", "dlc_long", "range")))
        if how == "crc":
            return ff.flip_crc(codec, frame)
        if how == "data_id":
            other = draw(st.integers(0, 0x7FF).filter(lambda i: i != frame.arbitration_id))
            return ff.reseal(codec, frame, other)
        if how in ("dlc_short", "dlc_long") and len(frame.data) > 3:
            return ff.resize(codec, frame, longer=how == "dlc_long")
        msg = codec.database.get_message_by_frame_id(frame.arbitration_id)
        ranged = [s for s in msg.signals if s.name not in ("CRC", "Counter") and s.length > 1]
        if not ranged:
            return ff.flip_crc(codec, frame)
        sig = draw(st.sampled_from(ranged))
        return ff.patch_signal(codec, frame, sig.name, (1 << sig.length) - 1)

    return build()


def accepted(codec: Codec, frame: can.Message) -> bool:
    """Whether a drive takes ``frame``: an e-stop whose format, length and CRC are right
    is honoured with any reason code (:func:`Codec.check_frame`), every other frame must
    decode."""
    try:
        if frame.arbitration_id == codec.frame_id(EStop):
            codec.check_frame(frame)
        else:
            codec.decode(frame)
    except FrameError:
        return False
    return True


def fuzz_frames(codec: Codec) -> st.SearchStrategy[can.Message]:
    """Half random, half adversarial; never a frame the codec accepts."""

    def broken(frame: can.Message) -> can.Message:
        if not accepted(codec, frame):
            return frame
        return ff.flip_crc(codec, frame)  # the odd random frame that is valid: break it

    return st.one_of(random_frames(codec), adversarial_frames(codec)).map(broken)


def addressees(codec: Codec, frame_id: int) -> tuple[int, ...]:
    """The drives that count a rejected frame with this id (the firmware's rule)."""
    if frame_id in (codec.frame_id(Sync), codec.frame_id(EStop)):
        return NODES
    nodes = codec.command_frame_nodes(frame_id)
    if nodes:
        return tuple(n for n in nodes if n in NODES)
    for n in NODES:
        if frame_id == codec.frame_id(ParamRequest, n):
            return (n,)
    return ()


@dataclass
class FuzzResult:
    """What a fuzzing session did."""

    frames_sent: int = 0
    syncs_seen: int = 0
    expected_rejects: dict[int, int] = field(default_factory=dict)
    counted_rejects: dict[int, float | None] = field(default_factory=dict)
    own_requests_rejected: dict[int, int] = field(default_factory=dict)
    foreign_frames: int = 0  #: ids no drive listens to (counted by the firmware as foreign)
    master_frames: int = 0  #: frames on drive-origin ids (the session's master rejects them)
    master_rejected: int | None = None
    run_exit: int | None = None
    firmware_alive: bool = False
    violations: int | None = None
    session_reason: str = ""
    wall_s: float = 0.0

    @property
    def all_counted(self) -> bool:
        """Each drive counted exactly the frames addressed to it (plus our own resyncs)."""
        return all(
            self.counted_rejects.get(n)
            == self.expected_rejects.get(n, 0) + self.own_requests_rejected.get(n, 0)
            for n in NODES
        )

    def to_json(self) -> dict[str, Any]:
        d = asdict(self)
        d["all_counted"] = self.all_counted
        return d


class _Injector(threading.Thread):
    """After every SYNC on the bus, send the next ``per_sync`` frames of the list."""

    def __init__(self, codec: Codec, frames: list[can.Message], per_sync: int) -> None:
        super().__init__(name="fuzz-injector", daemon=True)
        self.bus = open_bus(CHANNEL, "exovcan", fd=codec.is_fd)
        self.frames = frames
        self.per_sync = per_sync
        self.sent = 0
        self.syncs = 0
        self.stop_event = threading.Event()
        self.sync_id = codec.frame_id(Sync)

    def run(self) -> None:
        while not self.stop_event.is_set() and self.sent < len(self.frames):
            f = self.bus.recv(0.05)
            if f is None or f.arbitration_id != self.sync_id:
                continue
            self.syncs += 1
            late = self.bus.recv(0.0)
            while late is not None:  # behind: one batch for the newest SYNC only, no bursts
                self.syncs += late.arbitration_id == self.sync_id
                late = self.bus.recv(0.0)
            if self.syncs < 300:  # let the session enable its drives first
                continue
            for frame in self.frames[self.sent : self.sent + self.per_sync]:
                self.bus.send(frame)
            self.sent = min(len(self.frames), self.sent + self.per_sync)

    def close(self) -> None:
        self.stop_event.set()
        self.join(5.0)
        self.bus.shutdown()


def _read_rejects(codec: Codec, res: FuzzResult) -> None:
    """REJECT_COUNT of every drive, as a new master (its first requests may be rejected as
    stale against the session's parameter counters: those are counted and added)."""
    bus = open_bus(CHANNEL, "exovcan", fd=codec.is_fd)
    try:
        h = Harness(bus, codec, NODES, period_s=0.001, key=installation_key(create=True))
        h.master.start_session(5.0, 0.01)  # a new master: its own session
        for n in NODES:
            own = 0
            value = None
            for _ in range(4):
                value = h.read(n, Param.REJECT_COUNT, timeout_s=0.5)
                if value is not None:
                    break
                own += 1
            res.counted_rejects[n] = value
            res.own_requests_rejected[n] = own
    finally:
        bus.shutdown()


def _expect(codec: Codec, frames: list[can.Message], res: FuzzResult) -> None:
    for f in frames:
        who = addressees(codec, f.arbitration_id)
        for n in who:
            res.expected_rejects[n] = res.expected_rejects.get(n, 0) + 1
        base = f.arbitration_id & 0x780
        if base in (0x080, 0x180, 0x580, 0x700) and f.arbitration_id & 0x7F:
            res.master_frames += 1
        elif not who:
            res.foreign_frames += 1


def run_fuzz(frames: list[can.Message], workdir: Path, *, per_sync: int = 4) -> FuzzResult:
    """One fuzzing session with ``frames`` (``EXOHIL_VBUS_DIR`` must be a fresh dir)."""
    from exo_hil.report.analysis import analyze, read_for_analysis

    codec = Codec.load("exo.dbc")
    res = FuzzResult()
    t0 = time.monotonic()
    cycles = len(frames) // per_sync + 300
    duration = max(0.5, cycles * 0.0012)
    env = {"EXOHIL_SESSION__START_MOVE_S": "0.2", "EXOHIL_SESSION__RAMP_DOWN_S": "0.2"}
    fw = spawn(
        exo_hil_cmd("firmware", "--bus", CHANNEL, "--interface", "exovcan"),
        workdir / "firmware.log",
        env,
    )
    injector = _Injector(codec, frames, per_sync)
    injector.start()
    log_path = workdir / "session.mcap"
    run = spawn(
        exo_hil_cmd(
            "run", "--bus", CHANNEL, "--interface", "exovcan", "--sim", "none",
            "--duration", f"{duration:.3f}", "--log", str(log_path),
            "--summary-json", str(workdir / "summary.json"),
        ),
        workdir / "run.log",
        env,
    )  # fmt: skip
    try:
        res.run_exit = run.wait(180.0)
        injector.close()
        res.frames_sent = injector.sent
        res.syncs_seen = injector.syncs
        time.sleep(0.1)
        res.firmware_alive = fw.poll() is None
        if res.firmware_alive:
            _read_rejects(codec, res)
    finally:
        stop(run)
        stop(fw)
    _expect(codec, frames[: res.frames_sent], res)  # what was sent (the session may end first)
    summary = workdir / "summary.json"
    if summary.exists():
        data = json.loads(summary.read_text())
        res.master_rejected = sum((data.get("rejected_frames") or {}).values())
        res.session_reason = str(data.get("reason", ""))
    if log_path.exists():
        res.violations = analyze(read_for_analysis(log_path), keep_series=False).violations
    res.wall_s = time.monotonic() - t0
    return res


def expand(
    codec: Codec, templates: list[can.Message], n: int, rng: random.Random
) -> list[can.Message]:
    """``n`` frames: the templates, then variants with random bytes flipped (still invalid).

    Hypothesis draws at most a few kB per example, so it chooses the templates (ids,
    DLCs, payloads, the E2E breakage) and a seeded generator multiplies them.
    """
    out = list(templates[:n])
    while len(out) < n:
        t = templates[rng.randrange(len(templates))]
        data = bytearray(t.data)
        for _ in range(rng.randint(0, 3)):
            if data:
                data[rng.randrange(len(data))] ^= 1 << rng.randrange(8)
        frame = can.Message(
            arbitration_id=t.arbitration_id,
            is_extended_id=False,
            data=bytes(data),
            is_fd=t.is_fd,
            bitrate_switch=t.bitrate_switch,
        )
        # a flipped bit can undo the breakage (e.g. the CRC bit flipped back): break it
        out.append(ff.flip_crc(codec, frame) if accepted(codec, frame) else frame)
    return out


def fuzz(n_frames: int, fuzz_seed: int, workdir: Path, per_sync: int = 4) -> FuzzResult:
    """Draw frames from :func:`fuzz_frames` (seeded) and run one session with them."""
    codec = Codec.load("exo.dbc")
    pool: list[can.Message] = []

    @seed(fuzz_seed)
    @settings(
        max_examples=40,
        database=None,
        deadline=None,
        suppress_health_check=list(HealthCheck),
    )
    @given(st.lists(fuzz_frames(codec), min_size=10, max_size=30))
    def draw(templates: list[can.Message]) -> None:
        pool.extend(templates)

    draw()  # hypothesis' first examples are its simplest: pool many of them
    frames = expand(codec, pool[::-1], n_frames, random.Random(fuzz_seed))
    return run_fuzz(frames, workdir, per_sync=per_sync)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--frames", type=int, default=8000)
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--per-sync", type=int, default=4)
    p.add_argument("--json", type=Path, default=None)
    args = p.parse_args(argv)
    with short_vbus_dir("exf") as d:
        os.environ["EXOHIL_VBUS_DIR"] = str(d)
        res = fuzz(args.frames, args.seed, d, args.per_sync)
    text = json.dumps(res.to_json(), indent=2)
    print(text)
    if args.json:
        args.json.write_text(text + "\n", encoding="utf-8")
    ok = res.firmware_alive and res.run_exit == 0 and res.violations == 0 and res.all_counted
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
