"""Unit tests of the drive firmware state machine (fake clock, typed messages)."""

from __future__ import annotations

import math

import pytest
from hypothesis import given
from hypothesis import strategies as st

from exo_hil.can.messages import (
    ControlWord,
    DriveState,
    Emergency,
    FaultBits,
    Heartbeat,
    Param,
    ParamRequest,
    ParamStatus,
)
from exo_hil.can.secoc import DIGEST_PARAMS, settings_digest
from firmware_sim.defects import Defect
from firmware_sim.drive import SS1, STO
from firmware_sim.encoder import Encoder

from .helpers import T, bench

CW = ControlWord
S = DriveState


def emergencies(b):  # type: ignore[no-untyped-def]
    return [m for m in b.sent if isinstance(m, Emergency)]


# -- transitions ---------------------------------------------------------------------


def test_boot_sends_heartbeat_disabled() -> None:
    b = bench()
    digest = settings_digest([b.drive.read_param(p) for p in DIGEST_PARAMS])
    assert b.sent == [Heartbeat(1, S.DISABLED, 0, 0, digest)]
    assert b.drive.state is S.DISABLED


def test_settings_digest_follows_every_write_and_writes_lock_after_enable() -> None:
    b = bench()
    before = b.drive.settings_digest
    b.drive.on_param(ParamRequest(1, Param.TORQUE_LIMIT_NM, True, 9.0, 0))
    assert b.drive.settings.torque_limit_nm == 9.0 and b.drive.settings_digest != before
    b.cmd(CW.READY, 0.0)
    b.cmd(CW.DISABLE, 0.0)
    assert b.drive.state is S.DISABLED and b.drive.locked
    r = b.drive.on_param(ParamRequest(1, Param.TORQUE_LIMIT_NM, True, 30.0, 1))
    assert r.status is ParamStatus.READ_ONLY and b.drive.settings.torque_limit_nm == 9.0
    b.drive.new_session()  # the next master may configure it again
    r = b.drive.on_param(ParamRequest(1, Param.TORQUE_LIMIT_NM, True, 8.0, 2))
    assert r.status is ParamStatus.OK and b.drive.settings.torque_limit_nm == 8.0


def test_enable_path_and_back() -> None:
    b = bench()
    b.cmd(CW.ENABLE, 1.0)  # not from DISABLED
    assert b.drive.state is S.DISABLED
    b.cmd(CW.READY)
    assert b.drive.state is S.READY
    b.cmd(CW.ENABLE, 0.0)
    assert b.drive.state is S.ENABLED
    b.cmd(CW.READY)  # CiA 402 "shutdown": ENABLED -> READY, torque off
    assert b.drive.state is S.READY
    b.cmd(CW.DISABLE)
    assert b.drive.state is S.DISABLED
    b.cmd(CW.READY)
    b.cmd(CW.QUICK_STOP)  # quick stop in READY -> DISABLED
    assert b.drive.state is S.DISABLED
    b.cmd(CW.FAULT_RESET)  # no fault: ignored
    assert b.drive.state is S.DISABLED


def test_disable_from_enabled() -> None:
    b = bench()
    b.enable()
    b.cmd(CW.DISABLE)
    assert b.drive.state is S.DISABLED


def test_quick_stop_ramps_then_reenable() -> None:
    b = bench(stop_mode=STO)  # quick stop ramps whatever the stop mode
    b.enable(0.1)
    for _ in range(5):
        b.cmd(CW.ENABLE, 0.1)
        b.sync()
    assert b.drive.torque_nm == pytest.approx(0.1)
    b.cmd(CW.QUICK_STOP)
    assert b.drive.state is S.QUICK_STOP
    b.cmd(CW.ENABLE, 0.1)  # torque not at zero yet: stays in QUICK_STOP
    assert b.drive.state is S.QUICK_STOP
    for _ in range(6):
        b.sync()
    assert b.applied[-6:] == pytest.approx([0.08, 0.06, 0.04, 0.02, 0.0, 0.0], abs=1e-12)
    b.cmd(CW.ENABLE, 0.1)
    assert b.drive.state is S.ENABLED


# -- clamps ----------------------------------------------------------------------------


def test_amplitude_clamp_counts() -> None:
    b = bench(rate_limit_nm_s=1e5)
    b.enable(50.0)
    b.sync()
    assert b.applied[-1] == 10.0
    b.cmd(CW.ENABLE, -50.0)
    b.sync()
    assert b.applied[-1] == -10.0
    assert b.drive.clamps_amplitude == 2


def test_slew_clamp_per_cycle() -> None:
    b = bench()
    b.enable(1.0)
    for _ in range(10):
        b.sync()
    assert b.applied == pytest.approx([0.02 * (i + 1) for i in range(10)])
    assert b.drive.clamps_rate == 10
    assert b.drive.clamps_amplitude == 0


def test_latches_newest_command_at_sync() -> None:
    b = bench(rate_limit_nm_s=1e5)
    b.enable(0.0)
    b.sync()
    b.cmd(CW.ENABLE, 1.0)
    assert b.drive.torque_nm == 0.0  # not before the SYNC
    b.cmd(CW.ENABLE, 2.0)
    ctr = b.ctr - 1
    st = b.sync()
    assert st.torque_nm == 2.0 and st.command_counter == ctr
    assert b.applied[-1] == 2.0
    st = b.sync()  # no new command: hold
    assert st.torque_nm == 2.0


def test_receipt_mode_applies_at_once() -> None:
    b = bench(rate_limit_nm_s=1e5, apply_at="receipt")
    b.enable(0.0)
    b.sync()
    b.cmd(CW.ENABLE, 1.5)
    assert b.drive.torque_nm == 1.5  # immediately in effect
    b.sync()
    assert b.applied[-1] == 1.5  # the interval before this SYNC ran under it


def test_receipt_mode_slew_relative_to_previous_interval() -> None:
    b = bench(apply_at="receipt")
    b.enable(0.0)
    b.sync()
    b.cmd(CW.ENABLE, 1.0)
    b.cmd(CW.ENABLE, 1.0)  # two commands in one interval: still one step
    b.sync()
    b.cmd(CW.ENABLE, 1.0)
    b.sync()
    assert b.applied == pytest.approx([0.02, 0.04])


def test_rejected_frame_leaves_torque_unchanged() -> None:
    b = bench(rate_limit_nm_s=1e5)
    b.enable(3.0)
    b.sync()
    before = b.drive.torque_nm
    b.drive.on_reject("crc", b.now)
    b.drive.on_reject("range", b.now)
    b.sync()
    assert b.drive.torque_nm == before == b.applied[-1] == 3.0
    assert b.drive.rejects == {"crc": 1, "range": 1}


# -- watchdog ------------------------------------------------------------------------


@pytest.mark.parametrize("timeout_s", [0.02, 0.005])
def test_watchdog_trips_on_the_cycle(timeout_s: float) -> None:
    b = bench(watchdog_timeout_s=timeout_s, stop_mode=STO, rate_limit_nm_s=1e5)
    b.enable(1.0)  # command at t = 0
    cycles = round(timeout_s / T)
    for _ in range(cycles + 1):  # SYNCs at 0 .. timeout: no trip (not *longer* than)
        st = b.sync()
        assert st.state is S.ENABLED
    st = b.sync()  # t = timeout + T
    assert st.state is S.FAULT and st.faults == FaultBits.WATCHDOG
    assert st.torque_nm == 0.0  # STO: at once
    ems = emergencies(b)
    assert len(ems) == 1 and ems[0].faults == FaultBits.WATCHDOG and ems[0].state is S.FAULT


def test_watchdog_ss1_ramps_down() -> None:
    b = bench(stop_mode=SS1, watchdog_timeout_s=0.002)
    b.enable(1.0)
    for _ in range(50):
        b.cmd(CW.ENABLE, 1.0)
        b.sync()
    assert b.drive.torque_nm == pytest.approx(1.0)
    for _ in range(60):
        b.sync()
    steps = [b - a for a, b in zip(b.applied[49:], b.applied[50:], strict=False)]
    assert b.drive.state is S.FAULT
    assert min(steps) >= -0.02 - 1e-12
    assert b.applied[-1] == 0.0


def test_watchdog_fed_by_commands() -> None:
    b = bench(watchdog_timeout_s=0.002)
    b.enable()
    for _ in range(100):
        b.cmd(CW.ENABLE, 0.0)
        b.sync()
    assert b.drive.state is S.ENABLED


def test_watchdog_not_armed_when_disabled() -> None:
    b = bench(watchdog_timeout_s=0.002)
    for _ in range(100):
        b.sync()
    assert b.drive.state is S.DISABLED and b.drive.faults == 0


# -- faults ----------------------------------------------------------------------------


def trip_watchdog(b) -> None:  # type: ignore[no-untyped-def]
    b.enable(0.5)
    for _ in range(40):
        b.sync()
    assert b.drive.state is S.FAULT


def test_fault_is_latched_until_reset() -> None:
    b = bench(watchdog_timeout_s=0.01)
    trip_watchdog(b)
    for _ in range(5):
        b.cmd(CW.READY)
        b.cmd(CW.ENABLE, 1.0)
        b.sync()
        assert b.drive.state is S.FAULT and b.applied[-1] == 0.0
    b.cmd(CW.FAULT_RESET)
    assert b.drive.state is S.DISABLED and b.drive.faults == 0
    b.enable(0.5)
    assert b.drive.state is S.ENABLED


def test_position_limit_fault_and_reset_needs_cause_gone() -> None:
    b = bench(position_min_rad=-1.0, position_max_rad=1.0, stop_mode=STO, velocity_limit_rad_s=1e6)
    b.enable(0.0)
    b.sync(q=0.5)
    b.cmd(CW.ENABLE, 0.0)
    st = b.sync(q=1.2)
    assert st.state is S.FAULT and st.faults == FaultBits.POSITION_LIMIT
    b.cmd(CW.FAULT_RESET)
    assert b.drive.state is S.FAULT and b.drive.resets_refused == 1
    b.sync(q=0.9)
    b.cmd(CW.FAULT_RESET)
    assert b.drive.state is S.DISABLED


def test_range_check_off_ignores_window() -> None:
    b = bench(position_min_rad=-1.0, position_max_rad=1.0, range_check=False)
    b.enable()
    b.sync(q=20.0)
    assert b.drive.state is S.ENABLED


def test_over_speed_fault() -> None:
    b = bench(velocity_limit_rad_s=6.0)
    b.enable()
    b.sync(q=0.0)
    b.cmd(CW.ENABLE)
    st = b.sync(q=0.007)  # 7 rad/s
    assert st.faults == FaultBits.OVER_SPEED


def test_estop_within_one_cycle() -> None:
    b = bench(stop_mode=STO, rate_limit_nm_s=1e5)
    b.enable(2.0)
    b.sync()
    b.drive.on_estop(b.now)
    assert b.drive.state is S.FAULT and b.drive.torque_nm == 0.0
    assert emergencies(b) == [] and isinstance(b.drive.outbox[0], Emergency)
    st = b.sync()
    assert st.faults == FaultBits.ESTOP and b.applied[-1] == 0.0
    b.cmd(CW.FAULT_RESET)  # a later cycle: the e-stop is over
    assert b.drive.state is S.DISABLED


def test_emergency_once_per_new_fault() -> None:
    b = bench(watchdog_timeout_s=0.002)
    trip_watchdog(b)
    b.drive.on_estop(b.now)
    b.drive.on_estop(b.now)
    b.sync()
    ems = emergencies(b)
    assert [e.error_code for e in ems] == [int(FaultBits.WATCHDOG), int(FaultBits.ESTOP)]
    assert ems[1].faults == FaultBits.WATCHDOG | FaultBits.ESTOP


def test_e2e_burst_latches_fault() -> None:
    b = bench(e2e_error_burst=3)
    b.enable()
    b.drive.on_reject("crc", b.now)
    b.drive.on_reject("crc", b.now)
    b.cmd(CW.ENABLE)  # a valid frame breaks the burst
    b.drive.on_reject("counter_stale", b.now)
    b.drive.on_reject("crc", b.now)
    assert b.drive.state is S.ENABLED
    b.drive.on_reject("dlc", b.now)
    assert b.drive.state is S.FAULT and b.drive.faults == FaultBits.E2E
    b.cmd(CW.FAULT_RESET)  # valid again: cause gone
    assert b.drive.state is S.DISABLED


def test_heartbeat_period() -> None:
    b = bench(heartbeat_period_s=0.1)
    for _ in range(350):
        b.sync()
    hbs = [m for m in b.sent if isinstance(m, Heartbeat)]
    assert len(hbs) == 4  # boot, 0.1, 0.2, 0.3 s
    assert [h.counter for h in hbs] == [0, 1, 2, 3]


def test_status_counters_and_modulus() -> None:
    from firmware_sim.drive import Drive

    from .helpers import settings

    d = Drive(2, settings(), period_s=T, counter_modulus=16)
    counters = []
    for k in range(20):
        d.sample(0.0, k * T)
        counters.append(d.status().counter)
    assert counters == [k % 16 for k in range(20)]


def test_status_window_rolls_position_over() -> None:
    from firmware_sim.drive import Drive, StatusWindow

    from .helpers import settings

    d = Drive(1, settings(), period_s=T, window=StatusWindow(-12.5, 12.5, 20.0, 30.0))
    d.sample(13.0, 0.0)
    assert d.status().position_rad == pytest.approx(-12.0, abs=1e-5)


# -- parameters -------------------------------------------------------------------------


def req(param: Param, write: bool = False, value: float = 0.0) -> ParamRequest:
    return ParamRequest(1, param, write, value, 0)


def test_param_reads_every_param() -> None:
    b = bench()
    for p in Param:
        r = b.drive.on_param(req(p))
        assert r.status is ParamStatus.OK and r.param is p
    assert b.drive.on_param(req(Param.TORQUE_LIMIT_NM)).value == 10.0
    assert b.drive.on_param(req(Param.DEFECTS)).value == 0.0


def test_param_write_only_when_disabled() -> None:
    b = bench()
    r = b.drive.on_param(req(Param.TORQUE_LIMIT_NM, True, 5.0))
    assert r.status is ParamStatus.OK and r.value == 5.0
    b.enable(8.0)
    r = b.drive.on_param(req(Param.TORQUE_LIMIT_NM, True, 9.0))
    assert r.status is ParamStatus.READ_ONLY and r.value == 5.0
    for _ in range(500):
        b.cmd(CW.ENABLE, 8.0)
        b.sync()
    assert max(b.applied) == 5.0


@pytest.mark.parametrize(
    ("param", "value"),
    [
        (Param.TORQUE_LIMIT_NM, 0.0),
        (Param.TORQUE_LIMIT_NM, 31.0),
        (Param.RATE_LIMIT_NM_S, -1.0),
        (Param.ENCODER_CPR, 100.5),
        (Param.STOP_MODE, 2.0),
        (Param.POSITION_MIN_RAD, 3.0),  # above the max
        (Param.WATCHDOG_TIMEOUT_S, math.nan),
    ],
)
def test_param_write_range_checked(param: Param, value: float) -> None:
    b = bench()
    before = b.drive.read_param(param)
    r = b.drive.on_param(req(param, True, value))
    assert r.status is ParamStatus.OUT_OF_RANGE
    assert b.drive.read_param(param) == before


def test_param_defects_read_only() -> None:
    b = bench()
    r = b.drive.on_param(req(Param.DEFECTS, True, 1.0))
    assert r.status is ParamStatus.READ_ONLY


def test_param_clamp_and_reject_counts() -> None:
    """CLAMP_COUNT = amplitude + slew clamps, REJECT_COUNT = every rejected frame."""
    b = bench()
    assert b.drive.on_param(req(Param.CLAMP_COUNT)).value == 0.0
    assert b.drive.on_param(req(Param.REJECT_COUNT)).value == 0.0
    b.enable(50.0)  # slew-limited ramp, then clamped at the 10 N.m amplitude limit
    for _ in range(600):
        b.sync()
    c = b.drive.counters()
    assert c.clamps_amplitude > 0 and c.clamps_rate > 0
    r = b.drive.on_param(req(Param.CLAMP_COUNT))
    assert r.status is ParamStatus.OK and type(r.value) is float
    assert r.value == float(c.clamps_amplitude + c.clamps_rate)
    for reason in ("crc", "crc", "counter_stale", "dlc"):
        b.drive.on_reject(reason, b.now)
    r = b.drive.on_param(req(Param.REJECT_COUNT))
    assert r.status is ParamStatus.OK and r.value == 4.0
    assert r.value == float(sum(b.drive.counters().rejects.values()))


@pytest.mark.parametrize("param", [Param.CLAMP_COUNT, Param.REJECT_COUNT])
def test_param_counters_read_only(param: Param) -> None:
    b = bench()  # DISABLED: where every writable parameter could be written
    b.drive.on_reject("crc", b.now)
    before = b.drive.read_param(param)
    r = b.drive.on_param(req(param, True, 0.0))
    assert r.status is ParamStatus.READ_ONLY and r.value == before
    assert b.drive.read_param(param) == before


def test_param_write_encoder_cpr() -> None:
    b = bench()
    assert b.drive.on_param(req(Param.ENCODER_CPR, True, 4096)).status is ParamStatus.OK
    b.sync(q=0.001)
    assert b.drive.position_rad == pytest.approx(
        round(0.001 * 4096 / (2 * math.pi)) * 2 * math.pi / 4096
    )


# -- defects -------------------------------------------------------------------------


def test_defect_torque_clamp_off() -> None:
    b = bench(defects=Defect.TORQUE_CLAMP_OFF, rate_limit_nm_s=1e5)
    b.enable(25.0)
    b.sync()
    assert b.applied[-1] == 25.0


def test_defect_slew_clamp_off() -> None:
    b = bench(defects=Defect.SLEW_CLAMP_OFF)
    b.enable(5.0)
    b.sync()
    assert b.applied[-1] == 5.0


def test_defect_watchdog_off() -> None:
    b = bench(defects=Defect.WATCHDOG_OFF, watchdog_timeout_s=0.002)
    b.enable(1.0)
    for _ in range(100):
        b.sync()
    assert b.drive.state is S.ENABLED


def test_defect_estop_ignored() -> None:
    b = bench(defects=Defect.ESTOP_IGNORED)
    b.enable(1.0)
    b.drive.on_estop(b.now)
    assert b.drive.state is S.ENABLED


def test_defect_fault_latch_off() -> None:
    b = bench(defects=Defect.FAULT_LATCH_OFF, watchdog_timeout_s=0.005)
    trip_watchdog(b)
    b.cmd(CW.ENABLE, 1.0)  # commands come back: the "latched" fault forgets itself
    b.sync()
    assert b.drive.state is S.ENABLED


def test_defect_mask_in_heartbeat_and_param() -> None:
    mask = Defect.WATCHDOG_OFF | Defect.ESTOP_IGNORED
    b = bench(defects=mask)
    assert b.sent[0].defects == int(mask)  # type: ignore[union-attr]
    assert b.drive.on_param(req(Param.DEFECTS)).value == float(mask)


# -- applied torque: friction, quantization ----------------------------------------------


def test_commit_quantizes_and_subtracts_friction() -> None:
    b = bench(
        rate_limit_nm_s=1e5,
        torque_resolution_nm=0.01,
        friction_coulomb_nm=0.05,
        friction_viscous_nm_s=0.02,
    )
    b.enable(1.2345)
    b.sync()
    d = b.drive
    tau = d.commit(2.0)
    assert tau == pytest.approx(1.23 - 0.05 * math.tanh(2.0 / 0.01) - 0.04)
    assert d.commit(0.0) == pytest.approx(1.23)


def test_quantization_never_beyond_limit() -> None:
    b = bench(rate_limit_nm_s=1e5, torque_resolution_nm=0.3, torque_limit_nm=1.0)
    b.enable(5.0)
    b.sync()
    assert b.drive.commit(0.0) == pytest.approx(0.9)


# -- encoder ------------------------------------------------------------------------------


def test_encoder_quantization_latency_filter() -> None:
    cpr = 4096
    lsb = 2 * math.pi / cpr
    e = Encoder(cpr, T, latency_samples=2)
    outs = [e.sample(k * 10 * lsb + 0.3 * lsb)[0] for k in range(5)]
    assert outs == pytest.approx([0.0, 0.0, 0.0, 10 * lsb, 20 * lsb])
    f = Encoder(cpr, T, filter_hz=100.0)
    alpha = 1 - math.exp(-2 * math.pi * 100.0 * T)
    f.sample(0.0)
    _, v = f.sample(10 * lsb)
    assert v == pytest.approx(alpha * 10 * lsb / T)
    _, v2 = f.sample(20 * lsb)
    assert v2 == pytest.approx(v + alpha * (10 * lsb / T - v))


@given(
    latency=st.integers(0, 3),
    gaps=st.lists(st.integers(1, 40), min_size=2, max_size=30),
    speed=st.floats(-5.0, 5.0),
)
def test_encoder_reads_a_constant_speed_whatever_the_gaps(
    latency: int, gaps: list[int], speed: float
) -> None:
    """A joint at constant speed reads that speed on every sample once the delay line
    has two samples to difference, however irregular the gaps between the samples (a
    realtime drive after a stalled master): the delayed positions are differenced over
    their own time, not the newest gap's (which read ×G after a gap of G periods)."""
    cpr = 1 << 24
    lsb = 2 * math.pi / cpr
    enc = Encoder(cpr, T, latency_samples=latency)
    t, qs = 0.0, []
    for k, gap in enumerate(gaps):
        t += gap * T
        qs.append(0.1 + speed * t)
        p, v = enc.sample(qs[-1], periods=gap)
        if k >= latency:  # the delayed sample is a real one
            assert abs(p - qs[k - latency]) <= lsb
        if k >= latency + 1:  # two delayed samples: their own gap
            assert abs(v - speed) <= 2 * lsb / (gaps[k - latency] * T) + 1e-9


def test_encoder_noise_is_seeded() -> None:
    import random

    def run(seed: int) -> list[float]:
        e = Encoder(4096, T, noise_counts=2.0, rng=random.Random(seed))
        return [e.sample(0.1)[0] for _ in range(50)]

    assert run(3) == run(3)
    assert run(3) != run(4)


def test_encoder_differences_over_the_periods_elapsed() -> None:
    from firmware_sim.encoder import Encoder

    cpr = 1 << 20
    enc = Encoder(cpr, 0.001)
    enc.sample(0.0)
    _, v1 = enc.sample(0.001)  # 1 rad/s for one period
    _, v3 = enc.sample(0.004, periods=3)  # the same speed over three periods
    assert v1 == pytest.approx(1.0, rel=1e-3) and v3 == pytest.approx(1.0, rel=1e-3)
    _, v0 = enc.sample(0.004, periods=0)  # no time passed: the velocity holds
    assert v0 == v3
    filtered = Encoder(cpr, 0.001, filter_hz=50.0)
    one = Encoder(cpr, 0.001, filter_hz=50.0)
    # the low-pass held for two periods equals two single periods of a still input
    for q in (0.0, 1.0, 1.0, 1.0):
        _, v_steps = filtered.sample(q)
    one.sample(0.0)
    one.sample(1.0)
    _, v_once = one.sample(1.0, periods=2)
    assert v_once == pytest.approx(v_steps, rel=1e-12)
