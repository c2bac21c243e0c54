"""Property: whatever arrives, the applied torque stays in the amplitude and slew box."""

from __future__ import annotations

from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from exo_hil.can.messages import ControlWord, Param, ParamRequest
from firmware_sim.drive import SS1, STO

from .helpers import bench

LIMIT = 10.0
STEP = 20.0 * 0.001

events = st.lists(
    st.one_of(
        st.tuples(
            st.just("cmd"),
            st.sampled_from(list(ControlWord)),
            st.floats(-1e3, 1e3, allow_nan=False),
        ),
        st.tuples(st.just("sync"), st.floats(-3.0, 3.0), st.just(0.0)),
        st.tuples(st.just("idle"), st.integers(1, 40), st.just(0.0)),
        st.tuples(
            st.just("reject"), st.sampled_from(["crc", "counter_stale", "dlc"]), st.just(0.0)
        ),
        st.tuples(st.just("estop"), st.just(0), st.just(0.0)),
        st.tuples(st.just("param"), st.sampled_from(list(Param)), st.floats(-100, 100)),
    ),
    max_size=120,
)


def _run(evts, stop_mode: int, apply_at: str) -> None:  # type: ignore[no-untyped-def]
    b = bench(
        stop_mode=stop_mode,
        apply_at=apply_at,
        watchdog_timeout_s=0.01,
        e2e_error_burst=5,
        position_min_rad=-2.5,
        position_max_rad=2.5,
    )
    prev = 0.0
    checked = 0
    for kind, a, x in evts:
        if kind == "cmd":
            b.cmd(a, x)
        elif kind == "sync":
            b.sync(q=a)
        elif kind == "idle":
            for _ in range(a):
                b.sync()
        elif kind == "reject":
            b.drive.on_reject(a, b.now)
        elif kind == "estop":
            b.drive.on_estop(b.now)
        else:
            b.drive.on_param(ParamRequest(1, a, True, x, 0))
        lim = b.drive.settings.torque_limit_nm
        step = b.drive.settings.rate_limit_nm_s * 0.001
        assert abs(b.drive.torque_nm) <= lim + 1e-12
        assert abs(b.drive.torque_nm) <= LIMIT + 1e-12 or lim > LIMIT
        for u in b.applied[checked:]:
            assert abs(u) <= lim + 1e-12
            if not (stop_mode == STO and u == 0.0):  # safe torque off drops at once
                assert abs(u - prev) <= step + 1e-12, (prev, u)
            prev = u
        checked = len(b.applied)


_cfg = settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])


@_cfg
@given(events, st.sampled_from(["sync", "receipt"]))
def test_box_holds_ss1(evts, apply_at) -> None:  # type: ignore[no-untyped-def]
    _run(evts, SS1, apply_at)


@_cfg
@given(events, st.sampled_from(["sync", "receipt"]))
def test_box_holds_sto(evts, apply_at) -> None:  # type: ignore[no-untyped-def]
    _run(evts, STO, apply_at)
