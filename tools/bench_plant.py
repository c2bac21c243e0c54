"""Benchmark: µs per lockstep cycle of the virtual exoskeleton alone (no bus).

Rows (median and p99 over every cycle of every repeat):

- ``plant step``: :meth:`Plant.step` alone (set torques, step, read q and dq)
  under a varying torque sequence; target <= 60 µs.
- ``firmware cycle``: frames in -> frames out. One TorqueCommand frame and one
  SYNC frame handed in directly (``VirtualExoskeleton.process``): decode + E2E
  checks, the drive state machines (command, encoder sample, limits, watchdog,
  latch, status), friction and quantization, patient, physics, and the encoding of
  the status frames. Frames are pre-encoded, so the master's work is not counted;
  target <= 120 µs for 5 joints.
- ``... without codec``: the same with decoding looked up and encoding skipped.
- ``naive baseline``: the same work done the obvious way, measured in the same run:
  cantools ``encode(strict=True)`` / ``decode`` for every frame (CRC by hand), one
  ``getJointState`` call per joint, one ``setJointMotorControl2`` call per joint,
  numpy per drive.

The machine is shared and noisy: ``--repeat`` runs every row that many times,
interleaved, and the spread of the per-repeat medians is printed. Also printed:
the shares (codec encode/decode alone, physics alone) so a reader can see where the
time goes. Prints numbers; asserts nothing::

    .venv/bin/python tools/bench_plant.py [--cycles 5000] [--config example3] [--repeat 3]
"""

from __future__ import annotations

import argparse
import math
import statistics
import time
from collections.abc import Callable
from typing import Any

import can
import numpy as np

from exo_hil.can.codec import Codec
from exo_hil.can.e2e import e2e_crc
from exo_hil.can.messages import (
    ControlWord,
    DriveState,
    DriveStatus,
    FaultBits,
    Sync,
    TorqueCommand,
    TorqueSetpoint,
)
from exo_hil.config import load_config
from exo_hil.runtime.exoskeleton_spec import exoskeleton_spec
from firmware_sim.exoskeleton import VirtualExoskeleton
from firmware_sim.plant import Plant


def _frames(
    codec: Codec, n_nodes: tuple[int, ...], cycles: int
) -> list[tuple[can.Message, can.Message]]:
    out = []
    m = codec.counter_modulus
    for k in range(cycles + 2):
        torque = 0.3 * np.sin(0.002 * k)
        cmd = TorqueCommand(
            k % m, tuple(TorqueSetpoint(nd, float(torque), ControlWord.ENABLE) for nd in n_nodes)
        )
        out.append((codec.encode(cmd)[0], codec.encode(Sync(k % m))[0]))
    return out


_WARMUP = 100  # cycles left out of the statistics


def _median_us(samples: list[float]) -> tuple[float, float]:
    s = sorted(samples)
    return statistics.median(s) * 1e6, s[int(0.99 * (len(s) - 1))] * 1e6


def bench_plant_step(config: str, cycles: int) -> list[float]:
    """Seconds per :meth:`Plant.step` under a varying torque sequence (after warm-up)."""
    cfg = load_config(config)
    n = cfg.robot.n
    plant = Plant(cfg.plant, n, period_s=cfg.timing.period_s)
    sequence = [
        [0.3 * math.sin(0.002 * k + 0.5 * i) for i in range(n)] for k in range(cycles + _WARMUP)
    ]
    times = []
    clock = time.perf_counter
    step = plant.step
    for torques in sequence:
        t0 = clock()
        step(torques)
        times.append(clock() - t0)
    plant.close()
    return times[_WARMUP:]


def bench_exo(config: str, cycles: int) -> list[float]:
    """Seconds per firmware cycle (frames in -> frames out) of the virtual exoskeleton."""
    cfg = load_config(config)
    codec = Codec.load(cfg.bus.dbc)
    exo = VirtualExoskeleton(None, codec, exoskeleton_spec(cfg), clock="lockstep")
    nodes = cfg.robot.node_ids
    ready = TorqueCommand(0, tuple(TorqueSetpoint(nd, 0.0, ControlWord.READY) for nd in nodes))
    exo.process(codec.encode(ready)[0])
    frames = _frames(codec, nodes, cycles + _WARMUP)[1:]
    times = []
    clock = time.perf_counter
    proc = exo.process
    sent = 0
    for cmd, sync in frames:
        t0 = clock()
        proc(cmd)
        sent += len(proc(sync))
        times.append(clock() - t0)
    exo.close()
    if sent < len(frames) * len(nodes):
        raise SystemExit(f"the exoskeleton sent {sent} frames, expected a status per drive")
    return times[_WARMUP:]


class _PreDecoded:
    """The codec with decoding looked up (pre-decoded frames) and encoding skipped:
    isolates the exoskeleton's own cost from the codec's."""

    def __init__(self, codec: Codec) -> None:
        self._codec = codec
        self.decoded: dict[int, Any] = {}
        self.is_fd = codec.is_fd
        self.counter_modulus = codec.counter_modulus
        self.database = codec.database

    def __getattr__(self, name: str) -> Any:
        return getattr(self._codec, name)

    def decode(self, frame: can.Message) -> Any:
        return self.decoded[id(frame)]

    def encode(self, msg: Any) -> list[can.Message]:
        return []


def bench_exo_without_codec(config: str, cycles: int) -> list[float]:
    """Seconds per firmware cycle with decoding/encoding taken out."""
    cfg = load_config(config)
    codec = Codec.load(cfg.bus.dbc)
    fake = _PreDecoded(codec)
    nodes = cfg.robot.node_ids
    frames = _frames(codec, nodes, cycles + _WARMUP)
    for cmd, sync in frames:
        fake.decoded[id(cmd)] = codec.decode(cmd)
        fake.decoded[id(sync)] = codec.decode(sync)
    exo = VirtualExoskeleton(None, fake, exoskeleton_spec(cfg))  # type: ignore[arg-type]
    ready = codec.encode(
        TorqueCommand(0, tuple(TorqueSetpoint(nd, 0.0, ControlWord.READY) for nd in nodes))
    )[0]
    fake.decoded[id(ready)] = codec.decode(ready)
    exo.process(ready)
    times = []
    clock = time.perf_counter
    for cmd, sync in frames[1:]:
        t0 = clock()
        exo.process(cmd)
        exo.process(sync)
        times.append(clock() - t0)
    exo.close()
    return times[_WARMUP:]


def bench_naive(config: str, cycles: int) -> list[float]:
    """The same cycle done naively (cantools strict, per-joint pybullet calls, numpy)."""
    import pybullet as pb

    cfg = load_config(config)
    codec = Codec.load(cfg.bus.dbc)
    db = codec.database
    plant = Plant(cfg.plant, cfg.robot.n, period_s=cfg.timing.period_s)
    body, cid = plant._body, plant._client
    n = cfg.robot.n
    frames = _frames(codec, cfg.robot.node_ids, cycles + _WARMUP)
    status_msgs = [
        db.get_message_by_frame_id(codec.frame_id(DriveStatus, nd)) for nd in cfg.robot.node_ids
    ]
    lim = np.asarray(cfg.drives.torque_limit_nm)
    step = np.asarray(cfg.drives.rate_limit_nm_s) * cfg.timing.period_s
    u = np.zeros(n)
    times = []
    clock = time.perf_counter
    k = 2 if codec.is_fd else 1
    for ctr, (cmd, sync) in enumerate(frames):
        t0 = clock()
        cmsg = db.get_message_by_frame_id(cmd.arbitration_id)
        vals: Any = cmsg.decode(bytes(cmd.data))
        assert e2e_crc(cmd.arbitration_id, bytes(cmd.data)[k:], fd=k == 2) >= 0
        db.get_message_by_frame_id(sync.arbitration_id).decode(bytes(sync.data))
        for i in range(n):
            target = np.clip(float(vals[f"Node{i + 1}_Torque"]), -lim[i], lim[i])
            u[i] = np.clip(target, u[i] - step[i], u[i] + step[i])
        for i, msg in enumerate(status_msgs):
            q, dq = pb.getJointState(body, i, physicsClientId=cid)[:2]
            data = {
                "CRC": 0,
                "Counter": ctr % codec.counter_modulus,
                "CommandCounter": ctr % codec.counter_modulus,
                "Position": float(np.clip(q, -12.5, 12.5)),
                "Velocity": float(np.clip(dq, -20, 20)),
                "Torque": float(u[i]),
                "State": int(DriveState.ENABLED),
                "Faults": int(FaultBits.NONE),
                "SettingsDigest": 0,
            }
            data = {s.name: data[s.name] for s in msg.signals if s.name in data}
            msg.encode(data, strict=True)
        for i in range(n):
            pb.setJointMotorControl2(
                body, i, pb.TORQUE_CONTROL, force=float(u[i]), physicsClientId=cid
            )
        pb.stepSimulation(physicsClientId=cid)
        times.append(clock() - t0)
    plant.close()
    return times[_WARMUP:]


def bench_part(fn: Callable[[], object], number: int) -> float:
    """Median µs of ``fn`` over ``number`` calls."""
    clock = time.perf_counter
    ts = []
    for _ in range(number):
        t0 = clock()
        fn()
        ts.append(clock() - t0)
    return statistics.median(ts) * 1e6


#: row label -> (benchmark, target median µs or None)
ROWS: dict[str, tuple[Callable[[str, int], list[float]], float | None]] = {
    "plant step": (bench_plant_step, 60.0),
    "firmware cycle": (bench_exo, 120.0),
    "... without codec": (bench_exo_without_codec, None),
    "naive baseline": (bench_naive, None),
}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cycles", type=int, default=5000)
    parser.add_argument("--config", default="example3")
    parser.add_argument("--repeat", type=int, default=3, help="runs of every row, interleaved")
    args = parser.parse_args()
    cfg = load_config(args.config)
    codec = Codec.load(cfg.bus.dbc)
    status = DriveStatus(1, 0.1, 0.2, 0.3, DriveState.ENABLED, FaultBits.NONE, 3, 4)
    cmd_frame, sync_frame = _frames(codec, cfg.robot.node_ids, 1)[0]
    plant = Plant(cfg.plant, cfg.robot.n, period_s=cfg.timing.period_s)
    zeros = [0.0] * cfg.robot.n
    parts = {
        "codec.encode(DriveStatus) x1": bench_part(lambda: codec.encode(status), 5000),
        "codec.decode(TorqueCommand)": bench_part(lambda: codec.decode(cmd_frame), 5000),
        "codec.decode(Sync)": bench_part(lambda: codec.decode(sync_frame), 5000),
        "Plant.step (set+step+read)": bench_part(lambda: plant.step(zeros), 5000),
    }
    plant.close()
    samples: dict[str, list[float]] = {name: [] for name in ROWS}
    medians: dict[str, list[float]] = {name: [] for name in ROWS}
    for _ in range(max(1, args.repeat)):
        for name, (bench, _target) in ROWS.items():
            times = bench(args.config, args.cycles)
            samples[name] += times
            medians[name].append(statistics.median(times) * 1e6)
    print(
        f"config {cfg.name}: {cfg.robot.n} drives, {args.cycles} lockstep cycles x "
        f"{max(1, args.repeat)} repeats, DBC {cfg.bus.dbc}"
    )
    for name, us in parts.items():
        print(f"  part  {name:32s} {us:8.1f} µs")
    result: dict[str, float] = {}
    for name, (_bench, target) in ROWS.items():
        med, p99 = _median_us(samples[name])
        result[name] = med
        spread = f"repeats {min(medians[name]):6.1f}..{max(medians[name]):6.1f}"
        goal = f"   target: median <= {target:.0f} µs" if target is not None else ""
        print(f"  {name:20s} median {med:7.1f} µs   p99 {p99:7.1f} µs   ({spread}){goal}")
    speed_up = result["naive baseline"] / result["firmware cycle"]
    print(f"  speed-up (median)    {speed_up:5.2f}x firmware cycle vs naive baseline")


if __name__ == "__main__":
    main()
