"""Golden test: the virtual exoskeleton's lockstep behaviour is pinned bit for bit.

A seeded, varying frame sequence (torque commands with steps beyond the amplitude
and slew limits, state changes, missing commands that trip the watchdog, fault
resets, corrupted and repeated frames, parameter requests, an EStop) is run through
:meth:`VirtualExoskeleton.process` for 2000 SYNCs in several configurations. The
SHA-256 of every frame the exoskeleton sends (id, flags and bytes, in order), of the
drives' counters and of the final plant state (``float.hex`` of q and dq) must match
the values below.

The expected values were generated with the code of commit 252a55d (before the
per-cycle optimisation of firmware_sim), by running::

    .venv/bin/python tests/firmware/test_golden_cycle.py

which prints the table. Regenerate them only for an intended change of behaviour.

The frame hashes (not q and dq) were regenerated for the authenticated protocol of
issue #21: the statuses and heartbeats carry the drives' settings digest (and the
heartbeat grew to 8 / 6 bytes); the physics is unchanged (q and dq as before).
"""

from __future__ import annotations

import hashlib
import math
import random
import sys
from typing import Any

import can
import pytest

from exo_hil.can.codec import Codec
from exo_hil.can.messages import (
    ControlWord,
    DriveState,
    DriveStatus,
    EStop,
    Param,
    ParamRequest,
    StopReason,
    Sync,
    TorqueCommand,
    TorqueSetpoint,
)
from exo_hil.config import Config, load_config
from exo_hil.runtime.exoskeleton_spec import exoskeleton_spec
from firmware_sim.exoskeleton import VirtualExoskeleton

CYCLES = 2000

#: name -> (config source, dotted overrides, clock, dbc, defects)
CASES: dict[str, tuple[str | None, dict[str, Any], str, str, tuple[str, ...]]] = {
    "default5": (None, {}, "lockstep", "exo.dbc", ()),
    "example1": ("example1", {}, "lockstep", "exo.dbc", ()),
    "example2": ("example2", {"patient.payload_start_s": 0.5}, "lockstep", "exo.dbc", ()),
    # a noiseless encoder with latency (arm8's): the delay line the bank's kernel steps
    "latency5": (None, {"drives.encoder_latency_samples": 3}, "realtime", "exo.dbc", ()),
    # every optional model term on: encoder noise and latency, patient stiffness,
    # damping, spasticity and effort, end stops with range check, STO
    "loaded5": (
        None,
        {
            "drives.encoder_noise_counts": 3.0,
            "drives.encoder_latency_samples": 2,
            "drives.stop_mode": "sto",
            "drives.range_check": "on",
            "drives.position_min_rad": -0.6,
            "drives.position_max_rad": 0.9,
            "plant.model": "realistic",
            "plant.substeps": 2,
            "patient.stiffness_nm_rad": 0.5,
            "patient.damping_nm_s_rad": 0.1,
            "patient.spasticity_nm_s_rad": 0.4,
            "patient.spasticity_threshold_rad_s": 0.05,
            "patient.effort_nm": 0.3,
            "patient.payload_nm": -1.0,
            "patient.payload_joint": 3,
            "patient.payload_start_s": 1.0,
        },
        "lockstep",
        "exo.dbc",
        (),
    ),
    # commands applied on receipt; no filter, quantization or friction
    "receipt3": (
        "example1",
        {
            "drives.apply_at": "receipt",
            "drives.velocity_filter_hz": 0.0,
            "drives.torque_resolution_nm": 0.0,
            "drives.friction_coulomb_nm": 0.0,
            "drives.friction_viscous_nm_s": 0.0,
        },
        "lockstep",
        "exo.dbc",
        (),
    ),
    "classic5": (None, {"bus.dbc": "exo_classic.dbc"}, "lockstep", "exo_classic.dbc", ()),
    # realtime clock on a fake wall clock that advances one period per SYNC
    "realtime5": (None, {}, "realtime", "exo.dbc", ()),
    # broken drives (defect injection)
    "defects3": (
        "example1",
        {},
        "lockstep",
        "exo.dbc",
        ("fault_latch_off", "e2e_check_off", "torque_clamp_off", "estop_ignored"),
    ),
    "defects5": (None, {}, "lockstep", "exo.dbc", ("slew_clamp_off", "watchdog_off")),
}


def _config(source: str | None, overrides: dict[str, Any]) -> Config:
    return load_config(source, overrides=overrides, environ={})


def _corrupt(frame: can.Message) -> can.Message:
    data = bytearray(frame.data)
    data[-1] ^= 0x01
    return can.Message(
        arbitration_id=frame.arbitration_id,
        data=bytes(data),
        is_extended_id=False,
        is_fd=frame.is_fd,
        bitrate_switch=frame.bitrate_switch,
    )


def run_case(
    name: str, cycles: int = CYCLES, compiled_drives: bool | None = None
) -> tuple[str, list[str], list[str]]:
    """SHA-256 of the frames out and counters, and the final q, dq as ``float.hex``
    (``compiled_drives``: the drives as the compiled bank or the scalar reference;
    None: the exoskeleton's own choice for the clock)."""
    source, overrides, clock, dbc, defects = CASES[name]
    cfg = _config(source, overrides)
    codec = Codec.load(dbc)
    period = cfg.timing.period_s
    wall = [100.0]
    exo = VirtualExoskeleton(
        None,
        codec,
        exoskeleton_spec(cfg),
        clock=clock,
        seed=11,
        defects=defects,
        environ={"EXOHIL_ALLOW_DEFECTS": "1"},
        time_source=lambda: wall[0],
        compiled_drives=compiled_drives,
    )
    nodes = cfg.robot.node_ids
    n = len(nodes)
    m = codec.counter_modulus
    rng = random.Random(20240601)
    digest = hashlib.sha256()
    ctr = {"cmd": 0, "sync": 0, "param": 0, "estop": 0}

    def nxt(kind: str) -> int:
        c = ctr[kind]
        ctr[kind] = (c + 1) % m
        return c

    def command(controls: list[int], torques: list[float]) -> list[can.Message]:
        sps = tuple(
            TorqueSetpoint(nd, tq, ControlWord(cw))
            for nd, tq, cw in zip(nodes, torques, controls, strict=True)
        )
        return codec.encode(TorqueCommand(nxt("cmd"), sps))

    # the master's view of each drive's state, from the status frames it receives
    states = [int(DriveState.DISABLED)] * n
    index = {nd: i for i, nd in enumerate(nodes)}
    status_ids = {codec.frame_id(DriveStatus, nd) for nd in nodes}

    def feed(frame: can.Message) -> None:
        for f in exo.process(frame):
            digest.update(
                f.arbitration_id.to_bytes(2, "little")
                + bytes((f.is_fd, f.bitrate_switch, len(f.data)))
                + bytes(f.data)
            )
            if f.arbitration_id in status_ids:
                st = codec.decode(f)
                assert isinstance(st, DriveStatus)
                states[index[st.node]] = int(st.state)

    # what a master sends to bring a drive in each state (towards) ENABLED
    towards = {
        int(DriveState.DISABLED): int(ControlWord.READY),
        int(DriveState.READY): int(ControlWord.ENABLE),
        int(DriveState.ENABLED): int(ControlWord.ENABLE),
        int(DriveState.QUICK_STOP): int(ControlWord.ENABLE),
        int(DriveState.FAULT): int(ControlWord.FAULT_RESET),
    }
    freq = [0.5 + 0.7 * i for i in range(n)]
    step = [0.0] * n
    for k in range(cycles):
        t = k * period
        r = rng.random()
        if not 300 <= k < 340:  # no commands for 40 cycles: the watchdog trips
            torques = []
            for i in range(n):
                if rng.random() < 0.004:
                    step[i] += rng.choice((-12.0, -0.5, 0.5, 12.0))  # amplitude / slew clamps
                step[i] *= 0.995
                tq = 1.5 * math.sin(2.0 * math.pi * freq[i] * t) + step[i] + rng.gauss(0.0, 0.005)
                torques.append(max(-25.0, min(25.0, tq)))
            cws = [towards[s] for s in states]
            if r < 0.004:
                cws[rng.randrange(n)] = int(ControlWord.QUICK_STOP)
            elif r < 0.006:
                cws[rng.randrange(n)] = int(ControlWord.DISABLE)
            elif r < 0.008:
                cws[rng.randrange(n)] = int(ControlWord.READY)
            frames = command(cws, torques)
            if 0.01 <= r < 0.02:
                frames = [_corrupt(frames[0]), *frames[1:]]  # CRC error
            for f in frames:
                feed(f)
            if 0.02 <= r < 0.03:
                for f in frames:
                    feed(f)  # repeated counter
        if 0.03 <= r < 0.04:
            write = rng.random() < 0.3  # refused unless the drive is DISABLED
            req = ParamRequest(
                nodes[rng.randrange(n)],
                rng.choice((Param.CLAMP_COUNT, Param.REJECT_COUNT, Param.TORQUE_LIMIT_NM)),
                write,
                9.5 if write else 0.0,
                nxt("param"),
            )
            for f in codec.encode(req):
                feed(f)
        if k == 1500:
            for f in codec.encode(EStop(StopReason.OPERATOR, nxt("estop"))):
                feed(f)
        wall[0] += period
        for f in codec.encode(Sync(nxt("sync"))):
            feed(f)
    for c in exo.counters():
        digest.update(repr(c).encode())
    digest.update(repr((exo.cycles, exo.ticks, exo.frames_in, exo.frames_out)).encode())
    q = [x.hex() for x in exo.q]
    dq = [x.hex() for x in exo.dq]
    exo.close()
    return digest.hexdigest(), q, dq


# Generated at commit 252a55d (see the module docstring).
GOLDEN: dict[str, tuple[str, list[str], list[str]]] = {
    "classic5": (
        "dfc6d5eb911305a180a37a6af7bc0b6f19a7c5e79f88730c4cbd218edb0a42f6",
        [
            "-0x1.1008c80107050p+0",
            "-0x1.6fdf937100ffdp-1",
            "0x1.3d08c1c4d148cp+2",
            "0x1.2b5f35de17a46p-1",
            "-0x1.d08408c84bb04p+0",
        ],
        [
            "-0x1.2783e437cd4e2p+0",
            "0x1.716cba9550329p+0",
            "0x1.6645fbbf7790ap+3",
            "-0x1.c88c229fb479fp+0",
            "-0x1.d90ba5f1ffe08p+2",
        ],
    ),
    "default5": (
        "2b84368a168c844e438aa4c950da6beeab6e02a59317fb03ad1ffef12f0b9f8c",
        [
            "-0x1.12401a32147dcp+0",
            "-0x1.6ae37cdf58679p-1",
            "0x1.3ace5dc0e8eb0p+2",
            "0x1.801029bd8c133p-1",
            "-0x1.cedf12864ffbap+0",
        ],
        [
            "-0x1.0f9b622930665p+0",
            "0x1.7328adf13a483p+0",
            "0x1.5f6556e967217p+3",
            "-0x1.ba5f5a6deab5bp-2",
            "-0x1.d507ebc7b7156p+2",
        ],
    ),
    "defects3": (
        "3e5c993db9fafb9d51dc275b61a17afab72d964fede8d0a6e7cbd4178b427ed4",
        ["-0x1.c732d8cd6ab0ep+1", "-0x1.eb454112d1803p-1", "0x1.eb538d06b918dp+0"],
        ["-0x1.158208bc255ddp+2", "-0x1.5e46a941f0dfcp-1", "-0x1.5d7b842978ca5p+2"],
    ),
    "defects5": (
        "2d0f3b290fff690dd0067ec8c6e9789d2724bacb38dc0303dd8cef495854beb7",
        [
            "-0x1.f79aa390539edp+0",
            "-0x1.b90fc327b1dbdp+1",
            "0x1.0319630a6013fp+2",
            "0x1.97b32173056acp+0",
            "-0x1.7594a1cc89575p+1",
        ],
        [
            "0x1.19046038a4f97p+2",
            "-0x1.51fc7ab84cab7p+1",
            "0x1.bb936391e1591p+2",
            "0x1.817f8f32f5812p+2",
            "-0x1.956a16f107bc7p+2",
        ],
    ),
    "example1": (
        "cba40061289b551f0369217fd5a46b1e0a10a60335c3df9a84cd332fcdce3ba1",
        ["-0x1.c70f959f26b9fp+1", "-0x1.e1fdb61f47446p-1", "0x1.f9afafca63b9cp+0"],
        ["-0x1.1c4eb4a85db04p+2", "-0x1.6398670bf18f8p-1", "-0x1.53887aef4de52p+2"],
    ),
    "example2": (
        "96338b0f03356d45b74f11995c86eb5b2e6fb49d40aad809963303ae7628a374",
        ["-0x1.cf39e9df82086p+1", "0x1.e6f5b37ca4ba0p+1", "-0x1.304696c85e32ap+1"],
        ["-0x1.42dc1733cad23p+2", "0x1.42b12aded79cap+2", "0x1.c474c19a7d598p+0"],
    ),
    "loaded5": (
        "74757512b081359bed5357810a08693dc89985d4b6d2f8a32e8337b466d3c66e",
        [
            "-0x1.45b1b75812278p-2",
            "-0x1.19e1f6618a40bp-2",
            "0x1.80fc433fa3a5dp-1",
            "0x1.98602ae19af60p-2",
            "-0x1.3932637b8ffb9p-1",
        ],
        [
            "0x1.23c7f40c512f5p+1",
            "0x1.c70e60a2c3202p-1",
            "-0x1.1059f8be4fe12p+2",
            "0x1.4d0e27574d493p+1",
            "-0x1.d51137cf1be6ep-8",
        ],
    ),
    "realtime5": (
        "af227ae44f8d7441024daa3aba82df85fcfd5877c959315df4a27ab75336b83b",
        [
            "-0x1.12401a32147dcp+0",
            "-0x1.6ae37cdf58679p-1",
            "0x1.3ace5dc0e8eb0p+2",
            "0x1.801029bd8c133p-1",
            "-0x1.cedf12864ffbap+0",
        ],
        [
            "-0x1.0f9b622930665p+0",
            "0x1.7328adf13a483p+0",
            "0x1.5f6556e967217p+3",
            "-0x1.ba5f5a6deab5bp-2",
            "-0x1.d507ebc7b7156p+2",
        ],
    ),
    "receipt3": (
        "c5d61c86bd6d2bf5670a5f15cca29e6777d7c31b4b38fba43512a35a7feac54e",
        ["-0x1.3672a22ba1555p+1", "-0x1.86084d3f84e63p-1", "0x1.0ecc328d64c12p+1"],
        ["-0x1.111bcf934bb1bp+2", "-0x1.b12a979e65406p+0", "-0x1.76353f4652d86p-1"],
    ),
    "latency5": (
        "5324bcec829e998b0178a2f8766eb7df67ab4aa8eef16643cd83df1ab4d7936f",
        [
            "-0x1.0b266a79ac485p+0",
            "-0x1.69f94f8876e63p-1",
            "0x1.38870e01676afp+2",
            "0x1.2c8c1511e785ep-1",
            "-0x1.35428e62af660p+1",
        ],
        [
            "-0x1.30dfb0c828424p-1",
            "0x1.68b243e368209p+0",
            "0x1.4396c0a0e3aa5p+3",
            "0x1.819854e7fef70p-3",
            "-0x1.0b98947a73191p+3",
        ],
    ),
}


@pytest.mark.parametrize("drives", ["reference", "bank"])
@pytest.mark.parametrize("name", sorted(CASES))
def test_golden_cycle(name: str, drives: str) -> None:
    """The same bits whether the drives are scalar reference drives or the compiled
    bank (every case, realtime and defects included)."""
    want = GOLDEN[name]
    got = run_case(name, compiled_drives=drives == "bank")
    assert got[1] == want[1], "final q differs"
    assert got[2] == want[2], "final dq differs"
    assert got[0] == want[0], "frames out or counters differ"


if __name__ == "__main__":
    names = sys.argv[1:] or sorted(CASES)
    print("GOLDEN: dict[str, tuple[str, list[str], list[str]]] = {")
    for case in names:
        h, q, dq = run_case(case)
        print(f"    {case!r}: (\n        {h!r},\n        {q!r},\n        {dq!r},\n    ),")
    print("}")
