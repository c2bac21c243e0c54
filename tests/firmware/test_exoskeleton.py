"""The virtual exoskeleton on a bus: a tiny master enables, reads params, trips watchdogs."""

from __future__ import annotations

import math

import can
import pytest

from exo_hil.can.codec import Codec
from exo_hil.can.messages import (
    ControlWord,
    DriveState,
    DriveStatus,
    Emergency,
    EStop,
    FaultBits,
    Heartbeat,
    Param,
    ParamResponse,
    ParamStatus,
    StopReason,
    Sync,
    TorqueCommand,
    TorqueSetpoint,
)
from exo_hil.errors import FirmwareError
from exo_hil.runtime.exoskeleton_spec import exoskeleton_spec
from firmware_sim.exoskeleton import VirtualExoskeleton

from .conftest import Master, make_config

CW = ControlWord
NODES = (1, 2, 3, 4, 5)
# Pronation and wrist have tiny inertias (≈ 5e-4 and 3e-3 kg·m²): keep them at 0 N·m
# in these tests or they spin up to the over-speed limit within a few cycles.
ARM = (1.0, 1.0, 1.0, 0.0, 0.0)


def arm(x: float) -> tuple[float, ...]:
    return tuple(x * a for a in ARM)


def of(msgs, kind):  # type: ignore[no-untyped-def]
    return [m for m in msgs if isinstance(m, kind)]


def cycle(master: Master, exo: VirtualExoskeleton, control=CW.ENABLE, torque=0.0):  # type: ignore[no-untyped-def]
    if control is not None:
        master.command(control, torque)
    master.sync()
    exo.poll(0.0)
    return master.collect()


@pytest.fixture
def rig(vbus_pair, codec: Codec):  # type: ignore[no-untyped-def]
    mbus, ebus = vbus_pair
    master = Master(mbus, codec, NODES)
    exo = VirtualExoskeleton(ebus, codec, exoskeleton_spec(make_config()), seed=1)
    yield master, exo
    exo.close()


def test_boot_enable_status_params_heartbeat(rig) -> None:  # type: ignore[no-untyped-def]
    master, exo = rig
    boot = master.collect()
    assert sorted(h.node for h in of(boot, Heartbeat)) == list(NODES)
    assert all(h.state is DriveState.DISABLED and h.defects == 0 for h in of(boot, Heartbeat))
    master.command(CW.READY)
    master.command(CW.ENABLE, 0.0)
    got = cycle(master, exo, None)
    statuses = of(got, DriveStatus)
    assert [s.node for s in statuses] == list(NODES)
    assert all(s.state is DriveState.ENABLED for s in statuses)
    for p in (Param.TORQUE_LIMIT_NM, Param.RATE_LIMIT_NM_S, Param.WATCHDOG_TIMEOUT_S):
        master.param(3, p)
    exo.poll(0.0)
    resp = of(master.collect(), ParamResponse)
    assert [(r.node, r.param, r.status) for r in resp] == [
        (3, Param.TORQUE_LIMIT_NM, ParamStatus.OK),
        (3, Param.RATE_LIMIT_NM_S, ParamStatus.OK),
        (3, Param.WATCHDOG_TIMEOUT_S, ParamStatus.OK),
    ]
    assert [r.value for r in resp] == pytest.approx([10.0, 20.0, 0.02])
    master.param(3, Param.TORQUE_LIMIT_NM, True, 5.0)  # enabled: refused
    exo.poll(0.0)
    assert of(master.collect(), ParamResponse)[0].status is ParamStatus.READ_ONLY
    for _ in range(120):
        got = cycle(master, exo, CW.ENABLE, arm(0.5))
    hbs = of(master.received, Heartbeat)
    assert len(hbs) == 5 * 2  # boot + t = 0.1 s
    assert all(h.state is DriveState.ENABLED for h in hbs[5:])
    last = of(got, DriveStatus)
    assert [s.torque_nm for s in last] == pytest.approx(arm(0.5))
    assert exo.counters()[0].clamps_rate == 24  # 0 -> 0.5 at 0.02 per cycle; the 25th is exact
    assert exo.q[2] > 0.001  # the elbow moved


def test_watchdog_trips_over_the_bus(rig) -> None:  # type: ignore[no-untyped-def]
    master, exo = rig
    master.collect()
    master.command(CW.READY)
    for _ in range(10):
        cycle(master, exo, CW.ENABLE, arm(0.2))
    # Commands stop; SYNCs go on. A command is stamped with the drives' clock, the time
    # of the SYNC before it: the last one (sent before SYNC 9) at t = 8 ms.
    states = []
    for _ in range(30):
        got = cycle(master, exo, None)
        states.append(of(got, DriveStatus)[0].state)
    first_fault = states.index(DriveState.FAULT)
    # SYNC 29 (t = 29 ms) is the first more than 20 ms after it: the 20th SYNC without one.
    assert first_fault == 29 - 10
    ems = of(master.received, Emergency)
    assert sorted(e.node for e in ems) == list(NODES)
    assert all(e.faults == FaultBits.WATCHDOG for e in ems)
    c = exo.counters()[2]
    assert c.state is DriveState.FAULT and c.faults == FaultBits.WATCHDOG


def test_corrupted_and_repeated_frames_rejected(rig, codec: Codec) -> None:  # type: ignore[no-untyped-def]
    master, exo = rig
    master.command(CW.READY)
    for _ in range(30):
        cycle(master, exo, CW.ENABLE, arm(1.0))
    before = [s.torque_nm for s in exo.drives]
    bad = codec.encode(
        TorqueCommand(master.cmd_ctr, tuple(TorqueSetpoint(n, -9.0, CW.ENABLE) for n in NODES))
    )[0]
    data = bytearray(bad.data)
    data[5] ^= 0x40
    master.bus.send(
        can.Message(
            arbitration_id=bad.arbitration_id, data=bytes(data), is_fd=True, is_extended_id=False
        )
    )
    good = codec.encode(
        TorqueCommand(
            master.cmd_ctr,
            tuple(TorqueSetpoint(n, t, CW.ENABLE) for n, t in zip(NODES, arm(1.0), strict=True)),
        )
    )[0]
    master.bus.send(good)
    master.bus.send(good)  # a repeat
    master.bus.send(
        can.Message(
            arbitration_id=good.arbitration_id,
            data=bytes(good.data[:8]),
            is_fd=True,
            is_extended_id=False,
        )
    )
    master.sync()
    exo.poll(0.0)
    after = [s.torque_nm for s in exo.drives]
    assert after == pytest.approx([min(b + 0.02, a) for a, b in zip(arm(1.0), before, strict=True)])
    c = exo.counters()[0]
    assert c.rejects == {"crc": 1, "counter_repeated": 1, "dlc": 1}


def test_estop_stops_every_drive_within_one_cycle(rig) -> None:  # type: ignore[no-untyped-def]
    master, exo = rig
    master.command(CW.READY)
    for _ in range(30):
        cycle(master, exo, CW.ENABLE, arm(0.4))
    master.send(EStop(StopReason.TEST, 0))
    master.command(CW.ENABLE, arm(0.4))
    got = cycle(master, exo, None)
    sts = of(got, DriveStatus)
    assert all(s.state is DriveState.FAULT and s.faults & FaultBits.ESTOP for s in sts)
    assert all(abs(s.torque_nm) <= 0.4 - 0.02 + 1e-9 for s in sts)  # SS1 ramp started
    assert len(of(got, Emergency)) == 5


def _run(codec: Codec, cfg, seed: int, cycles: int = 300) -> list[bytes]:  # type: ignore[no-untyped-def]
    exo = VirtualExoskeleton(None, codec, exoskeleton_spec(cfg), seed=seed)
    out: list[bytes] = []
    try:
        exo.process(
            codec.encode(TorqueCommand(0, tuple(TorqueSetpoint(n, 0.0, CW.READY) for n in NODES)))[
                0
            ]
        )
        for k in range(cycles):
            t = k * 0.001
            sps = tuple(TorqueSetpoint(n, 0.8 * math.sin(3 * t + n), CW.ENABLE) for n in NODES)
            exo.process(codec.encode(TorqueCommand((k + 1) % 256, sps))[0])
            out += [bytes(f.data) for f in exo.process(codec.encode(Sync(k % 256))[0])]
    finally:
        exo.close()
    return out


def test_lockstep_bit_for_bit_repeatable(codec: Codec) -> None:
    cfg = make_config(
        **{
            "drives.encoder_noise_counts": 3.0,
            "patient.effort_nm": 0.3,
            "patient.stiffness_nm_rad": 0.5,
            "patient.spasticity_nm_s_rad": 0.2,
            "patient.spasticity_threshold_rad_s": 0.05,
        }
    )
    a = _run(codec, cfg, seed=5)
    b = _run(codec, cfg, seed=5)
    c = _run(codec, cfg, seed=6)
    assert a == b
    assert a != c


def test_payload_acts_from_start_time(codec: Codec) -> None:
    start = 0.05
    cfg0 = make_config(**{"patient.payload_nm": 0.0})
    cfg1 = make_config(
        **{"patient.payload_nm": 2.0, "patient.payload_joint": 3, "patient.payload_start_s": start}
    )

    def traj(cfg):  # type: ignore[no-untyped-def]
        exo = VirtualExoskeleton(None, codec, exoskeleton_spec(cfg))
        qs = []
        try:
            for k in range(100):
                exo.process(codec.encode(Sync(k % 256))[0])
                qs.append(exo.q[2])
        finally:
            exo.close()
        return qs

    q0, q1 = traj(cfg0), traj(cfg1)
    k_start = round(start / 0.001)  # physics interval [t_k, t_k+T] after SYNC k = 50
    assert q1[:k_start] == q0[:k_start]
    assert all(b > a for a, b in zip(q0[k_start:], q1[k_start:], strict=True))


@pytest.mark.parametrize("apply_at", ["sync", "receipt"])
def test_apply_at_timing(codec: Codec, apply_at: str) -> None:
    cfg = make_config(
        **{
            "drives.apply_at": apply_at,
            "drives.rate_limit_nm_s": 1e4,
            "drives.friction_coulomb_nm": 0.0,
        }
    )
    exo = VirtualExoskeleton(None, codec, exoskeleton_spec(cfg))
    try:

        def frames(msg):  # type: ignore[no-untyped-def]
            return [codec.decode(f) for f in exo.process(codec.encode(msg)[0])]

        frames(TorqueCommand(0, tuple(TorqueSetpoint(n, 0.0, CW.READY) for n in NODES)))
        frames(Sync(0))
        frames(
            TorqueCommand(
                1, tuple(TorqueSetpoint(n, 1.0 if n == 5 else 0.0, CW.ENABLE) for n in NODES)
            )
        )
        st1 = of(frames(Sync(1)), DriveStatus)[4]
        st2 = of(frames(Sync(2)), DriveStatus)[4]
    finally:
        exo.close()
    assert st1.torque_nm == pytest.approx(1.0)
    if apply_at == "sync":
        assert st1.velocity_rad_s == 0.0  # sampled before the torque acts
        assert st2.velocity_rad_s > 0.0
    else:
        assert st1.velocity_rad_s > 0.0  # y(k) already responds to the command of k-1


def test_defects_refused_without_env(codec: Codec) -> None:
    with pytest.raises(FirmwareError, match="EXOHIL_ALLOW_DEFECTS"):
        VirtualExoskeleton(
            None, codec, exoskeleton_spec(make_config()), defects=["watchdog_off"], environ={}
        )
    with pytest.raises(FirmwareError, match="unknown defect"):
        VirtualExoskeleton(
            None,
            codec,
            exoskeleton_spec(make_config()),
            defects=["bogus"],
            environ={"EXOHIL_ALLOW_DEFECTS": "1"},
        )


def test_defect_visible_in_heartbeat_and_param(vbus_pair, codec: Codec, caplog) -> None:  # type: ignore[no-untyped-def]
    mbus, ebus = vbus_pair
    master = Master(mbus, codec, NODES)
    with caplog.at_level("WARNING"):
        exo = VirtualExoskeleton(
            ebus,
            codec,
            exoskeleton_spec(make_config()),
            defects=["estop_ignored"],
            environ={"EXOHIL_ALLOW_DEFECTS": "1"},
        )
    try:
        assert "DEFECT INJECTION ACTIVE" in caplog.text
        hbs = of(master.collect(), Heartbeat)
        assert {h.defects for h in hbs} == {0x10}
        master.param(2, Param.DEFECTS)
        exo.poll(0.0)
        (resp,) = of(master.collect(), ParamResponse)
        assert resp.value == 16.0
    finally:
        exo.close()


def test_e2e_check_off_defect_applies_corrupt_frames(codec: Codec) -> None:
    exo = VirtualExoskeleton(
        None,
        codec,
        exoskeleton_spec(make_config(**{"drives.rate_limit_nm_s": 1e4})),
        defects=["e2e_check_off"],
        environ={"EXOHIL_ALLOW_DEFECTS": "1"},
    )
    try:
        exo.process(
            codec.encode(TorqueCommand(0, tuple(TorqueSetpoint(n, 0.0, CW.READY) for n in NODES)))[
                0
            ]
        )
        f = codec.encode(TorqueCommand(1, tuple(TorqueSetpoint(n, 2.0, CW.ENABLE) for n in NODES)))[
            0
        ]
        data = bytearray(f.data)
        data[0] ^= 0xFF  # break the CRC only
        exo.process(
            can.Message(
                arbitration_id=f.arbitration_id, data=bytes(data), is_fd=True, is_extended_id=False
            )
        )
        exo.process(codec.encode(Sync(0))[0])
        assert exo.drives[0].torque_nm == 2.0
    finally:
        exo.close()


def test_realistic_model_end_stops_and_range_check(codec: Codec) -> None:
    cfg = make_config(
        **{
            "plant.model": "realistic",
            "plant.initial_pose_rad": [0.0, 0.0, 0.3, 0.0, 0.0],
            "drives.position_min_rad": [-1.0, -0.5, 0.05, -1.3, -1.1],
            "drives.position_max_rad": [3.0, 3.0, 2.5, 1.3, 1.3],
            "drives.rate_limit_nm_s": 1e3,
        }
    )
    exo = VirtualExoskeleton(None, codec, exoskeleton_spec(cfg))
    try:
        exo.process(
            codec.encode(TorqueCommand(0, tuple(TorqueSetpoint(n, 0.0, CW.READY) for n in NODES)))[
                0
            ]
        )
        states = []
        for k in range(400):
            sps = tuple(TorqueSetpoint(n, -1.0 if n == 3 else 0.0, CW.ENABLE) for n in NODES)
            exo.process(codec.encode(TorqueCommand((k + 1) % 256, sps))[0])
            exo.process(codec.encode(Sync(k % 256))[0])
            states.append(exo.drives[2].state)
        assert exo.drives[2].faults & FaultBits.POSITION_LIMIT
        assert exo.q[2] >= -1e-3  # the elbow's mechanical end stop at 0 rad holds
    finally:
        exo.close()


def test_classic_can_profile() -> None:
    codec = Codec.load("exo_classic.dbc")
    exo = VirtualExoskeleton(
        None, codec, exoskeleton_spec(make_config(**{"bus.dbc": "exo_classic.dbc"}))
    )

    def send(msg):  # type: ignore[no-untyped-def]
        out = []
        for f in codec.encode(msg):
            out += [codec.decode(r) for r in exo.process(f)]
        return out

    try:
        send(TorqueCommand(0, tuple(TorqueSetpoint(n, 0.0, CW.READY) for n in NODES)))
        for k in range(40):  # counters wrap at 16
            sps = tuple(
                TorqueSetpoint(n, t, CW.ENABLE) for n, t in zip(NODES, arm(0.3), strict=True)
            )
            send(TorqueCommand((k + 1) % 16, sps))
            sts = of(send(Sync(k % 16)), DriveStatus)
        assert [s.state for s in sts] == [DriveState.ENABLED] * 5
        assert [s.torque_nm for s in sts] == pytest.approx(arm(0.3))
        assert all(c.rejects == {} for c in exo.counters())
        assert sts[0].counter == 39 % 16
    finally:
        exo.close()
