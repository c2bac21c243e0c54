"""Property: ``Drive.on_sync`` (the exoskeleton's in-line SYNC) equals sample, latch,
status called one after the other, whatever the events, settings and defects."""

from __future__ import annotations

import math
from typing import Any

from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from exo_hil.can.messages import ControlWord, DriveState, Param, ParamRequest, TorqueSetpoint
from firmware_sim.defects import Defect
from firmware_sim.drive import SS1, STO, Drive, StatusWindow

from .helpers import T
from .helpers import settings as drive_settings

# on this grid requests land exactly on base ± slew step (0.031 - 0.011 > 0.02)
torques = st.one_of(
    st.integers(-6, 6).map(lambda i: i * 0.01 + 0.001),
    st.floats(-30.0, 30.0, allow_nan=False),
)
events = st.lists(
    st.one_of(
        st.tuples(
            st.just("cmd"),
            st.sampled_from(list(ControlWord)),
            st.floats(-30.0, 30.0, allow_nan=False),
        ),
        # enabling: READY then ENABLE with a torque (FAULT_RESET first when faulted)
        st.tuples(st.just("enable"), st.just(0), torques),
        # a master's cycle: a command towards ENABLED with a torque, then SYNC with the
        # joint moved by dq
        *[st.tuples(st.just("step"), st.floats(-0.004, 0.004), torques)] * 4,
        # SYNC without a command; or after the joint moved far (limit faults)
        st.tuples(st.just("sync"), st.floats(-0.004, 0.004), st.just(0.0)),
        st.tuples(st.just("jump"), st.floats(-20.0, 20.0, allow_nan=False), st.just(0.0)),
        st.tuples(st.just("idle"), st.integers(1, 30), st.just(0.0)),
        st.tuples(st.just("reject"), st.sampled_from(["crc", "counter_stale"]), st.just(0.0)),
        st.tuples(st.just("estop"), st.just(0), st.just(0.0)),
        st.tuples(st.just("param"), st.sampled_from(list(Param)), st.floats(-100, 100)),
    ),
    min_size=20,
    max_size=200,
)
drive_kw = st.fixed_dictionaries(
    {
        "stop_mode": st.sampled_from([SS1, STO]),
        "apply_at": st.sampled_from(["sync", "receipt"]),
        "range_check": st.booleans(),
        "encoder_noise_counts": st.sampled_from([0.0, 2.0]),
        "encoder_latency_samples": st.sampled_from([0, 2]),
        "velocity_filter_hz": st.sampled_from([0.0, 250.0]),
        "torque_resolution_nm": st.sampled_from([0.0, 0.001]),
        "friction_coulomb_nm": st.sampled_from([0.0, 0.05]),
        "watchdog_timeout_s": st.sampled_from([0.005, 0.02]),
        "e2e_error_burst": st.sampled_from([0, 3]),
        "velocity_limit_rad_s": st.sampled_from([6.0, 1e3]),
    }
)
defect_masks = st.sampled_from(
    [0, int(Defect.TORQUE_CLAMP_OFF | Defect.SLEW_CLAMP_OFF), int(Defect.FAULT_LATCH_OFF)]
    + [int(d) for d in Defect if d]
)
#: what a master sends a drive in each state to get (back) to ENABLED
TOWARDS_ENABLED = {
    DriveState.DISABLED: ControlWord.READY,
    DriveState.READY: ControlWord.ENABLE,
    DriveState.ENABLED: ControlWord.ENABLE,
    DriveState.QUICK_STOP: ControlWord.ENABLE,
    DriveState.FAULT: ControlWord.FAULT_RESET,
}
WINDOW = StatusWindow(-12.5, 12.5, 20.0, 30.0)


def _snapshot(d: Drive) -> tuple[Any, ...]:
    return (d.counters(), d.position_rad, d.velocity_rad_s, list(d.outbox))


@settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(events, drive_kw, defect_masks)
def test_on_sync_equals_sample_latch_status(evts, kw, defects) -> None:  # type: ignore[no-untyped-def]
    a, b = (
        Drive(1, drive_settings(**kw), period_s=T, defects=defects, seed=5, window=WINDOW)
        for _ in range(2)
    )
    for d in (a, b):
        d.boot(0.0)
    k = 0
    q = 0.0
    ctr = 0

    def sync() -> None:
        nonlocal k
        now = k * T
        if kw["apply_at"] == "receipt" and k > 0:
            assert a.commit(0.1) == b.commit(0.1)
            a.end_interval()
            b.end_interval()
        got = a.on_sync(q, now)
        b.sample(q, now)
        b.latch()
        want = b.status()
        assert got == want
        assert type(got) is type(want)
        if kw["apply_at"] == "sync":
            ua, ub = a.commit(-0.2), b.commit(-0.2)
            assert ua == ub or (math.isnan(ua) and math.isnan(ub))
            a.end_interval(False)
            b.end_interval(False)
        k += 1

    for kind, x, y in evts:
        now = k * T
        if kind == "cmd":
            for d in (a, b):
                d.on_command(TorqueSetpoint(1, y, x), ctr, now)
            ctr = (ctr + 1) % 256
        elif kind == "enable":
            for cw in (ControlWord.FAULT_RESET, ControlWord.READY, ControlWord.ENABLE):
                for d in (a, b):
                    d.on_command(TorqueSetpoint(1, y, cw), ctr, now)
                ctr = (ctr + 1) % 256
        elif kind == "step":
            cw = TOWARDS_ENABLED[a.state]
            for d in (a, b):
                d.on_command(TorqueSetpoint(1, y, cw), ctr, now)
            ctr = (ctr + 1) % 256
            q += x
            sync()
        elif kind in ("sync", "jump"):
            q += x
            sync()
        elif kind == "idle":
            for _ in range(x):
                sync()
        elif kind == "reject":
            for d in (a, b):
                d.on_reject(x, now)
        elif kind == "estop":
            for d in (a, b):
                d.on_estop(now)
        else:
            assert a.on_param(ParamRequest(1, x, True, y, 0)) == b.on_param(
                ParamRequest(1, x, True, y, 0)
            )
        assert _snapshot(a) == _snapshot(b)
