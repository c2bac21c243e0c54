"""The drive's limits (firmware_sim.limits): one clamp and one check per fault, shared.

The scalar functions are what the reference drive decides with, the array twins what
the bank decides with; they agree bit for bit. Breaking the one shared slew bound makes
the conformance suite fail its slew check (a mutation test in the style of
``tests/conformance/test_mutation.py``, which breaks the drives by defect switches).
"""

from __future__ import annotations

import struct

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from exo_hil.can.codec import Codec
from exo_hil.config import load_config
from exo_hil.conformance import Harness, Status, run_suite
from exo_hil.keys import installation_key
from exo_hil.runtime.exoskeleton_spec import exoskeleton_spec
from exo_hil.runtime.loopback import loopback_pair
from firmware_sim import limits
from firmware_sim.exoskeleton import VirtualExoskeleton


def bits(x: float) -> bytes:
    return struct.pack("<d", x)


def test_clamp_amplitude_then_slew() -> None:
    assert limits.clamp_torque(15.0, 0.0, 10.0, 0.02) == (0.02, True, True)
    assert limits.clamp_torque(15.0, 9.99, 10.0, 0.02) == (10.0, True, False)
    assert limits.clamp_torque(-15.0, -9.0, 10.0, 2.0) == (-10.0, True, False)
    assert limits.clamp_torque(0.5, 0.0, 10.0, 0.02) == (0.02, False, True)
    assert limits.clamp_torque(-0.5, 0.0, 10.0, 0.02) == (-0.02, False, True)
    # off switches (the defects): nothing clamped
    assert limits.clamp_torque(15.0, 0.0, 10.0, 0.02, amplitude=False, slew=False) == (
        15.0,
        False,
        False,
    )
    assert limits.clamp_torque(15.0, 0.0, 10.0, 0.02, slew=False) == (10.0, True, False)


def test_a_request_at_the_slew_bound_is_not_a_clamp() -> None:
    # 0.031 - 0.011 > 0.02 in floats: round-off, not a clamp
    u, amp, rate = limits.clamp_torque(0.031, 0.011, 10.0, 0.02)
    assert (u, amp, rate) == (0.031, False, False)
    assert limits.clamp_torque(0.032, 0.011, 10.0, 0.02)[2]


def test_fault_checks() -> None:
    assert limits.position_fault(2.6, -1.5, 2.5, True)
    assert not limits.position_fault(2.6, -1.5, 2.5, False)
    assert not limits.position_fault(2.5, -1.5, 2.5, True)
    assert limits.speed_fault(-6.1, 6.0) and not limits.speed_fault(6.0, 6.0)
    assert limits.watchdog_expired(0.03, 0.0, 0.02 + 1e-9)
    assert not limits.watchdog_expired(0.02, 0.0, 0.02 + 1e-9)
    assert limits.roll_over(3.5, -2.0, 2.0, 4.0) == -0.5
    assert limits.roll_over(1.0, -2.0, 2.0, 4.0) == 1.0
    assert limits.saturate(7.0, 5.0) == 5.0 and limits.saturate(-7.0, 5.0) == -5.0


finite = st.floats(-50.0, 50.0, allow_nan=False, allow_subnormal=False)
positive = st.floats(1e-6, 30.0, allow_nan=False)


@given(
    st.lists(
        st.tuples(finite, finite, positive, st.floats(1e-6, 5.0), st.booleans(), st.booleans()),
        min_size=1,
        max_size=9,
    )
)
def test_array_clamp_is_the_scalar_clamp_bit_for_bit(
    rows: list[tuple[float, float, float, float, bool, bool]],
) -> None:
    req, base, lim, step, amp_on, slew_on = (np.array(c) for c in zip(*rows, strict=True))
    u, amp, rate = limits.clamp_torque_array(req, base, lim, step, amp_on, slew_on)
    for i, (r, b, li, s, a_on, s_on) in enumerate(rows):
        want = limits.clamp_torque(r, b, li, s, amplitude=a_on, slew=s_on)
        assert (bits(float(u[i])), bool(amp[i]), bool(rate[i])) == (
            bits(want[0]),
            want[1],
            want[2],
        )


@given(
    st.lists(
        st.tuples(finite, finite, positive, st.booleans(), finite, finite, positive),
        min_size=1,
        max_size=9,
    )
)
def test_array_checks_are_the_scalar_checks(
    rows: list[tuple[float, float, float, bool, float, float, float]],
) -> None:
    pos, lo, width, on = (np.array(c) for c in list(zip(*rows, strict=True))[:4])
    hi = lo + width
    got_pos = limits.position_fault_array(pos, lo, hi, on)
    got_speed = limits.speed_fault_array(pos, width)
    got_sat = limits.saturate_array(pos, width)
    for i, (p, lo_i, w, on_i, n, la, to) in enumerate(rows):
        assert bool(got_pos[i]) == limits.position_fault(p, lo_i, float(hi[i]), on_i)
        assert bool(got_speed[i]) == limits.speed_fault(p, w)
        assert bits(float(got_sat[i])) == bits(limits.saturate(p, w))
        got_wd = limits.watchdog_expired_array(n, np.array([la]), np.array([to]))
        assert bool(got_wd[0]) == limits.watchdog_expired(n, la, to)


def _slew_failures() -> set[str]:
    """The conformance checks that fail in-process against the virtual drives."""
    cfg = load_config(None, overrides={"drives.range_check": "on"}, environ={})
    codec = Codec.load(cfg.bus.dbc)
    a, b = loopback_pair("clamp-mutation", fd=codec.is_fd)
    key = installation_key(create=True)
    exo = VirtualExoskeleton(b, codec, exoskeleton_spec(cfg), key=key)
    try:
        h = Harness(
            a,
            codec,
            cfg.robot.node_ids,
            period_s=cfg.timing.period_s,
            pace=False,
            service=exo.poll,
            key=key,
        )
        suite = run_suite(h, cfg, channel="clamp-mutation", interface="loopback")
    finally:
        exo.close()
        a.shutdown()
        b.shutdown()
    return {r.id for r in suite.results if r.status in (Status.FAIL, Status.ERROR)}


@pytest.mark.conformance
def test_breaking_the_shared_slew_bound_fails_the_slew_check(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    real = limits.slew_window

    def four_times_wider(base_nm: limits.FloatArray, step_nm: limits.FloatArray):  # type: ignore[no-untyped-def]
        return real(base_nm, 4.0 * step_nm)

    monkeypatch.setattr(limits, "slew_window", four_times_wider)
    got = _slew_failures()
    assert "TRQ-SLEW-01" in got, sorted(got)
    # only the slew check and the run monitor see it: the clamp is that specific
    assert got <= {"TRQ-SLEW-01", "MON-01"}, sorted(got)
