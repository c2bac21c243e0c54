"""The drive bank equals n scalar reference drives, bit for bit.

Both kernels: the compiled one the exoskeleton runs, and the same function as plain
Python (what numba compiles, run by the interpreter).

Random settings (limits, stop mode, timing mode, quantization, friction, encoder
noise and latency, E2E burst), random defects, and random event sequences (commands
with every control word, SYNCs with any number of elapsed periods, commits, rejects,
e-stops, parameter reads and writes, silences long enough for the watchdog): every
frame the bank sends, every torque it commits and every counter must be what n
:class:`ReferenceDrive` objects, stepped one after the other, give. Floats are
compared by their bits (``repr`` keeps the sign of zero and every digit).
"""

from __future__ import annotations

from typing import Any

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from exo_hil.can.codec import Codec
from exo_hil.can.messages import (
    ControlWord,
    DriveState,
    Message,
    Param,
    ParamRequest,
    TorqueSetpoint,
)
from exo_hil.runtime.exoskeleton_spec import exoskeleton_spec
from firmware_sim.bank import DriveBank, ReferenceBank, make_bank
from firmware_sim.defects import Defect
from firmware_sim.exoskeleton import VirtualExoskeleton
from firmware_sim.reference import ReferenceDrive
from firmware_sim.settings import SS1, STO, DriveSettings, StatusWindow

T = 0.001
DRIVE_DEFECTS = [
    Defect.TORQUE_CLAMP_OFF,
    Defect.SLEW_CLAMP_OFF,
    Defect.WATCHDOG_OFF,
    Defect.ESTOP_IGNORED,
    Defect.FAULT_LATCH_OFF,
]


@st.composite
def drive_settings(draw: st.DrawFn) -> DriveSettings:
    lo = draw(st.floats(-2.0, -0.05))
    return DriveSettings(
        torque_limit_nm=draw(st.floats(0.1, 15.0)),
        rate_limit_nm_s=draw(st.sampled_from([20.0, 500.0, 1e4]) | st.floats(0.5, 1e4)),
        watchdog_timeout_s=draw(st.sampled_from([0.002, 0.005, 0.02])),
        encoder_cpr=draw(st.sampled_from([1024, 131072, 1 << 20])),
        position_min_rad=lo,
        position_max_rad=lo + draw(st.floats(2.1, 4.0)),
        velocity_limit_rad_s=draw(st.floats(1.5, 20.0)),
        stop_mode=draw(st.sampled_from([STO, SS1])),
        heartbeat_period_s=draw(st.sampled_from([0.003, 0.1])),
        range_check=draw(st.booleans()),
        friction_coulomb_nm=draw(st.sampled_from([0.0, 0.0, 0.3])),
        friction_viscous_nm_s=draw(st.sampled_from([0.0, 0.05])),
        torque_resolution_nm=draw(st.sampled_from([0.0, 0.001, 0.07])),
        encoder_noise_counts=draw(st.sampled_from([0.0, 0.0, 1.5])),
        encoder_latency_samples=draw(st.sampled_from([0, 0, 2])),
        velocity_filter_hz=draw(st.sampled_from([0.0, 40.0])),
        e2e_error_burst=draw(st.sampled_from([0, 3])),
        apply_at=draw(st.sampled_from(["sync", "receipt"])),
    )


windows = st.sampled_from(
    [
        StatusWindow(),
        StatusWindow(-1.0, 1.0, 3.0, 4.0),
    ]
)
torques = st.floats(-40.0, 40.0, allow_nan=False)
#: per-SYNC motion of each joint [rad]: mostly within the speed limit, sometimes not
moves = st.one_of(
    st.floats(-0.002, 0.002),
    st.floats(-0.002, 0.002),
    st.floats(-0.002, 0.002),
    st.floats(-0.5, 0.5),
)
events = st.lists(
    st.one_of(
        st.tuples(st.just("cmd"), st.integers(0, 7), st.sampled_from(list(ControlWord)), torques),
        st.tuples(st.just("enable"), st.integers(0, 7), torques, st.just(0)),
        st.tuples(
            st.just("sync"),
            st.lists(moves, min_size=8, max_size=8),
            st.sampled_from([1, 1, 1, 1, 1, 0, 2, 3]),
            st.just(0),
        ),
        st.tuples(
            st.just("commit"), st.lists(torques, min_size=8, max_size=8), st.booleans(), st.just(0)
        ),
        st.tuples(
            st.just("reject"), st.integers(0, 7), st.sampled_from(["crc", "counter"]), st.just(0)
        ),
        st.tuples(st.just("estop"), st.integers(0, 7), st.just(0), st.just(0)),
        st.tuples(
            st.just("param"),
            st.integers(0, 7),
            st.sampled_from(list(Param)),
            st.floats(-5.0, 200.0, allow_nan=False),
        ),
        st.tuples(st.just("silence"), st.integers(1, 30), st.just(0), st.just(0)),
        # cycles in a row: every drive commanded, SYNC, commit (what a session does)
        st.tuples(
            st.just("run"),
            st.integers(1, 40),
            st.lists(torques | st.floats(-0.05, 0.05), min_size=8, max_size=8),
            st.lists(moves, min_size=8, max_size=8),
        ),
    ),
    max_size=60,
)


def _r(msgs: list[Message] | list[float] | Any) -> str:
    return repr(msgs)


@pytest.mark.parametrize("compiled", [True, False], ids=["compiled", "python"])
@settings(max_examples=120, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    st.lists(st.tuples(drive_settings(), windows), min_size=1, max_size=8),
    st.lists(st.sampled_from(DRIVE_DEFECTS), min_size=0, max_size=3).map(set),
    events,
)
def test_bank_and_reference_agree_bit_for_bit(
    compiled: bool,
    drives: list[tuple[DriveSettings, StatusWindow]],
    defect_set: set[Defect],
    evts: list[tuple[Any, Any, Any, Any]],
) -> None:
    n = len(drives)
    defects = 0
    for d in defect_set:
        defects |= int(d)
    nodes = list(range(1, n + 1))
    seeds = [11 * i + 3 for i in range(n)]
    kw: dict[str, Any] = {
        "period_s": T,
        "counter_modulus": 16,
        "defects": defects,
        "seeds": seeds,
        "windows": [w for _, w in drives],
    }
    bank = DriveBank(nodes, [s for s, _ in drives], compiled=compiled, **kw)
    ref_bank = ReferenceBank(nodes, [s for s, _ in drives], **kw)
    refs = list(ref_bank.drives)
    k = 0
    ctr = 0
    q = [0.0] * n
    for d in (*bank.drives, *refs):
        d.boot(0.0)

    def drain(ds: Any) -> list[Message]:
        out: list[Message] = []
        for d in ds:
            out += d.outbox
            d.outbox.clear()
        return out

    assert _r(drain(bank.drives)) == _r(drain(refs))

    def sync(moved: list[float], periods: int) -> None:
        nonlocal k, q
        now = k * T
        q = [qi + step for qi, step in zip(q, moved, strict=False)]
        got = bank.on_sync(q, now, periods)
        want = ref_bank.on_sync(q, now, periods)
        assert _r(got) == _r(want)
        k += 1

    def commit(velocity: list[float], recompute: bool) -> None:
        got_t = bank.commit(velocity[:n])
        want_t = ref_bank.commit(velocity[:n])
        assert _r(got_t) == _r(want_t)
        assert _r(bank.applied_torques()) == _r(ref_bank.applied_torques())
        bank.end_interval(recompute)
        ref_bank.end_interval(recompute)

    for kind, a, b, c in evts:
        now = k * T
        if kind in ("cmd", "enable", "reject", "estop", "param"):
            a %= n
        if kind == "run":
            for i, (dd, rr) in enumerate(zip(bank.drives, refs, strict=True)):
                # from any state towards ENABLED (a session's start-up)
                for cw in (ControlWord.FAULT_RESET, ControlWord.READY):
                    dd.on_command(TorqueSetpoint(i + 1, 0.0, cw), ctr, k * T)
                    rr.on_command(TorqueSetpoint(i + 1, 0.0, cw), ctr, k * T)
            for _ in range(a):
                for i, (dd, rr) in enumerate(zip(bank.drives, refs, strict=True)):
                    sp = TorqueSetpoint(i + 1, b[i], ControlWord.ENABLE)
                    dd.on_command(sp, ctr, k * T)
                    rr.on_command(sp, ctr, k * T)
                ctr = (ctr + 1) % 16
                sync(c, 1)
                commit([x * 100.0 for x in c], recompute=True)
        elif kind in ("cmd", "enable"):
            cw = b if kind == "cmd" else ControlWord.ENABLE
            torque = c if kind == "cmd" else b
            if kind == "enable":
                for dd in (bank.drives[a], refs[a]):
                    dd.on_command(TorqueSetpoint(a + 1, 0.0, ControlWord.READY), ctr, now)
            for dd in (bank.drives[a], refs[a]):
                dd.on_command(TorqueSetpoint(a + 1, torque, cw), ctr, now)
            ctr = (ctr + 1) % 16
        elif kind == "sync":
            sync(a, b)
        elif kind == "commit":
            commit(a, b)
        elif kind == "reject":
            bank.drives[a].on_reject(b, now)
            refs[a].on_reject(b, now)
        elif kind == "estop":
            bank.drives[a].on_estop(now)
            refs[a].on_estop(now)
        elif kind == "param":
            req = ParamRequest(a + 1, b, True, c, 0)
            assert _r(bank.drives[a].on_param(req)) == _r(refs[a].on_param(req))
        elif kind == "silence":
            k += a  # the watchdog's time passes without a SYNC
            for dd in (*bank.drives, *refs):
                dd.tick(k * T)
        assert _r(drain(bank.drives)) == _r(drain(refs))
        assert _r([d.counters() for d in bank.drives]) == _r([d.counters() for d in refs])
        assert _r([(d.torque_nm, d.position_rad, d.velocity_rad_s) for d in bank.drives]) == _r(
            [(d.torque_nm, d.position_rad, d.velocity_rad_s) for d in refs]
        )


def test_a_fault_on_one_drive_stays_on_that_drive() -> None:
    s = DriveSettings(watchdog_timeout_s=0.002)
    bank = DriveBank([1, 2, 3], [s, s, s], period_s=T)
    for i, d in enumerate(bank.drives):
        d.boot(0.0)
        d.on_command(TorqueSetpoint(i + 1, 0.0, ControlWord.READY), 0, 0.0)
        d.on_command(TorqueSetpoint(i + 1, 1.0, ControlWord.ENABLE), 1, 0.0)
    bank.drives[1].on_estop(0.0)
    out = bank.on_sync([0.0, 0.0, 0.0], 0.001)
    states = [m.state for m in out if type(m).__name__ == "DriveStatus"]
    assert states == [DriveState.ENABLED, DriveState.FAULT, DriveState.ENABLED]
    assert bank.commit([0.0, 0.0, 0.0]) == [0.02, 0.0, 0.02]


def test_samples_without_elapsed_time_and_after_a_gap_match_the_reference() -> None:
    """The encoder's edge cases: a first sample with no period elapsed, a repeated
    sample, a gap of several periods (realtime sync loss); filtered and not."""
    for filter_hz in (0.0, 40.0):
        s = DriveSettings(velocity_filter_hz=filter_hz, velocity_limit_rad_s=100.0)
        bank = DriveBank([1, 2], [s, s], period_s=T)
        refs = [ReferenceDrive(node, s, period_s=T) for node in (1, 2)]
        for k, (q, periods) in enumerate([(0.1, 0), (0.1005, 0), (0.101, 1), (0.2, 3), (0.21, 1)]):
            got = bank.on_sync([q, -q], k * T, periods)
            want = [r.on_sync(qi, k * T, periods) for r, qi in zip(refs, (q, -q), strict=True)]
            statuses = [m for m in got if type(m).__name__ == "DriveStatus"]
            assert repr(statuses) == repr(want)


def test_one_drive_alone_is_its_own_bank_and_steps_like_the_reference() -> None:
    """A Drive built alone (what the drive unit tests build) steps through the kernel
    on its own column; its queued messages stay in its outbox, as the reference's."""
    s = DriveSettings(heartbeat_period_s=0.003, torque_resolution_nm=0.001)
    alone = DriveBank([3], [s], period_s=T).drives[0]
    ref = ReferenceDrive(3, s, period_s=T)
    for d in (alone, ref):
        d.boot(0.0)
        d.on_command(TorqueSetpoint(3, 0.0, ControlWord.READY), 0, 0.0)
    for k in range(12):
        now = k * T
        sts = []
        for d in (alone, ref):
            d.on_command(TorqueSetpoint(3, 0.004 * k, ControlWord.ENABLE), k, now)
            sts.append((d.on_sync(0.01 * k, now), d.commit(0.1), list(d.outbox)))
            d.outbox.clear()
            d.end_interval(k % 2 == 0)
        assert repr(sts[0]) == repr(sts[1])
    assert alone.column == 0 and alone.bank.n == 1


def test_the_exoskeleton_steps_the_bank_in_realtime_and_scalar_drives_in_lockstep() -> None:
    from exo_hil.config import load_config

    spec = exoskeleton_spec(load_config(None, environ={}))
    codec = Codec.load("exo.dbc")
    kinds = {}
    for clock in ("lockstep", "realtime"):
        exo = VirtualExoskeleton(None, codec, spec, clock=clock, time_source=lambda: 0.0)
        kinds[clock] = type(exo.bank)
        exo.close()
    assert kinds == {"lockstep": ReferenceBank, "realtime": DriveBank}
    assert isinstance(make_bank(True, [1], [DriveSettings()], period_s=T), DriveBank)


def test_a_wrong_number_of_settings_is_a_one_line_error() -> None:
    from exo_hil.errors import FirmwareError

    for cls in (DriveBank, ReferenceBank):
        with pytest.raises(FirmwareError, match=r"expected 2 settings \(one per node\), got 1"):
            cls([1, 2], [DriveSettings()], period_s=T)
    with pytest.raises(FirmwareError, match="expected at most 62 drives, got 63"):
        DriveBank(list(range(63)), [DriveSettings()] * 63, period_s=T)


def test_the_kernel_is_compiled_when_the_bank_is_built_not_on_its_first_sync() -> None:
    """numba compiles (or loads its cache) on a dispatcher's first call: a bank that
    left it to its first SYNC would spend 0.2-3 s there, after a realtime process
    locked its memory."""
    import subprocess
    import sys

    probe = (
        "from firmware_sim import bank; from firmware_sim.settings import DriveSettings; "
        "bank.DriveBank([1], [DriveSettings()], period_s=0.001); "
        "print(len(bank._KERNEL.signatures))"
    )
    out = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "1"  # in a fresh interpreter, before any SYNC
