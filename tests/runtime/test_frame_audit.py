"""The batch frame audit of a log equals the frame-by-frame one, on any mix of valid,
corrupted and foreign frames in either direction."""

from __future__ import annotations

from pathlib import Path

import can
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from exo_hil.can.codec import Codec
from exo_hil.can.messages import (
    ControlWord,
    DriveState,
    DriveStatus,
    FaultBits,
    Heartbeat,
    Sync,
    TorqueCommand,
    TorqueSetpoint,
)
from exo_hil.report.frames import FrameAudit, frame_audit
from exo_hil.report.logfile import read_log
from exo_hil.runtime.recorder import SessionRecorder

CODECS = {name: Codec.load(name) for name in ("exo.dbc", "exo_classic.dbc")}
NODES = [1, 2, 3, 5]  # node 4 is on the bus but not configured; 5 and 7 share a frame


@st.composite
def _frame(draw: st.DrawFn, codec: Codec) -> can.Message:
    kind = draw(st.sampled_from(["command", "command", "status", "status", "sync", "heartbeat"]))
    torque = st.floats(-3.0, 3.0, allow_nan=False).map(lambda x: round(x, 2))
    counter = draw(st.integers(0, codec.counter_modulus - 1))
    node = draw(st.sampled_from([1, 2, 3, 4, 5, 7]))
    if kind == "command":
        nodes = draw(st.lists(st.sampled_from([1, 2, 3, 4, 5, 7]), min_size=1, unique=True))
        control = st.sampled_from([ControlWord.ENABLE, ControlWord.QUICK_STOP])
        points = tuple(TorqueSetpoint(n, draw(torque), draw(control)) for n in nodes)
        msg: object = TorqueCommand(counter, points)
    elif kind == "status":
        msg = DriveStatus(
            node, 0.5, -0.25, draw(torque), DriveState.ENABLED, FaultBits.NONE, 3, counter
        )
    elif kind == "sync":
        msg = Sync(counter)
    else:
        msg = Heartbeat(node, DriveState.READY, 0, counter)
    frames = codec.encode(msg)  # type: ignore[arg-type]
    frame = frames[draw(st.integers(0, len(frames) - 1))]
    data = bytearray(frame.data)
    fault = draw(st.sampled_from(["none"] * 6 + ["byte", "short", "fd", "error", "ext", "id"]))
    ident, fd, err, ext = frame.arbitration_id, bool(frame.is_fd), False, False
    if fault == "byte" and data:
        data[draw(st.integers(0, len(data) - 1))] ^= draw(st.integers(1, 255))
    elif fault == "short":
        data = data[: draw(st.integers(0, max(len(data) - 1, 0)))]
    elif fault == "fd":
        fd = not fd
    elif fault == "error":
        err = True
    elif fault == "ext":
        ext = True
    elif fault == "id":
        ident = draw(st.sampled_from([0x7FF, 0x123, 0x000]))
    return can.Message(
        arbitration_id=ident,
        data=bytes(data),
        is_fd=fd,
        is_error_frame=err,
        is_extended_id=ext,
        is_rx=draw(st.booleans()),
    )


def _equal(a: FrameAudit, b: FrameAudit) -> None:
    assert (a.frames, a.undecodable, a.commands, a.statuses) == (
        b.frames,
        b.undecodable,
        b.commands,
        b.statuses,
    )
    for name in ("commanded", "control", "applied", "position", "velocity", "state"):
        for x, y in zip(getattr(a, name), getattr(b, name), strict=True):
            assert x.shape == y.shape and np.array_equal(x, y), name


@pytest.mark.parametrize("dbc", sorted(CODECS))
@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(data=st.data())
def test_batch_audit_equals_the_frame_by_frame_audit(
    dbc: str, data: st.DataObject, tmp_path_factory: pytest.TempPathFactory
) -> None:
    codec = CODECS[dbc]
    frames = data.draw(st.lists(_frame(codec), max_size=60))
    path = tmp_path_factory.mktemp("audit") / "a.mcap"
    rec = SessionRecorder(path, ["a"], clock_ns=lambda: 1_000)
    for f in frames:
        rec.on_message_received(f)
    rec.close()
    log = read_log(path)
    batch = frame_audit(log, codec, NODES)
    _equal(batch, frame_audit(log, codec, NODES, batch=False))
    assert batch.frames == len(frames)


def test_the_audit_of_a_clean_log_counts_every_command_and_status(tmp_path: Path) -> None:
    codec = CODECS["exo.dbc"]
    path = tmp_path / "c.mcap"
    rec = SessionRecorder(path, ["a"], clock_ns=lambda: 1_000)
    for k in range(100):
        cmd = TorqueCommand(k % 256, (TorqueSetpoint(1, 0.01 * k, ControlWord.ENABLE),))
        for f in codec.encode(cmd):
            f.is_rx = False
            rec.on_message_received(f)
        st_ = DriveStatus(1, 0.0, 0.0, -0.01 * k, DriveState.ENABLED, FaultBits.NONE, k, k % 256)
        rec.on_message_received(codec.encode(st_)[0])
    rec.close()
    audit = frame_audit(read_log(path), codec, [1])
    assert (audit.frames, audit.undecodable, audit.commands, audit.statuses) == (200, 0, 100, 100)
    assert np.allclose(audit.commanded[0], 0.01 * np.arange(100), atol=1e-6)
    assert np.allclose(audit.applied[0], -0.01 * np.arange(100), atol=1e-6)
    assert (audit.control[0] == ControlWord.ENABLE).all()


@pytest.mark.parametrize(
    "bad",
    [
        [b"\x0a\x05\x09\x00"],  # a frame sub-message cut short
        [b"\xff\xff\xff", b"\x0a\x02\x4a\x10"],  # not protobuf; a payload past its end
    ],
    ids=["cut", "garbage"],
)
def test_malformed_can_messages_are_counted_not_fatal(tmp_path: Path, bad: list[bytes]) -> None:
    codec = CODECS["exo.dbc"]
    path = tmp_path / "m.mcap"
    rec = SessionRecorder(path, ["a"], clock_ns=lambda: 1_000)
    sync = codec.encode(Sync(3))[0]
    rec.on_message_received(sync)
    for data in bad:
        rec._flush_can()
        rec._log_can(data, 2_000)
    rec.use_clock(lambda: 3_000)
    rec.on_message_received(sync)
    rec.close()
    log = read_log(path)
    for batch in (True, False):
        audit = frame_audit(log, codec, [1], batch=batch)
        assert (audit.frames, audit.undecodable) == (2, 0)
    assert log.undecodable == {"/can": len(bad)}


def test_foreign_frames_are_read_as_received_and_are_not_commands(tmp_path: Path) -> None:
    codec = CODECS["exo.dbc"]
    path = tmp_path / "f.mcap"
    rec = SessionRecorder(path, ["a"], clock_ns=lambda: 1_000)
    cmd = TorqueCommand(1, (TorqueSetpoint(1, 0.5, ControlWord.ENABLE),))
    for f in codec.encode(cmd):
        f.is_rx = False
        rec.on_message_received(f)
    for f in codec.encode(TorqueCommand(2, (TorqueSetpoint(1, 9.0, ControlWord.ENABLE),))):
        f.is_rx = True
        rec.on_foreign_frame(f)  # a forger's: received, not the master's
    rec.close()
    log = read_log(path)
    from exo_hil.report.frames import can_fields

    assert [f[6] for f in can_fields(log)] == [False, True]
    assert log.undecodable == {}
    audit = frame_audit(log, codec, [1])
    assert audit.commands == 1 and np.allclose(audit.commanded[0], [0.5], atol=1e-6)


def test_which_status_pairs_the_rate_audit_judges() -> None:
    """The applied-torque rate limit (0.02 N·m a period here) is held against every
    pair of consecutive statuses of a lockstep log, but a torque taken off at once by
    a drive whose stop mode is STO; in a realtime log against the pairs whose later
    status is ENABLED."""
    from exo_hil.can.messages import DriveState
    from exo_hil.report.analysis import _rate_audit

    ms = 1_000_000
    on, fault, quick = int(DriveState.ENABLED), int(DriveState.FAULT), int(DriveState.QUICK_STOP)

    def violations(
        u: list[float], t_ms: list[int], states: list[int], *, sto: bool = True, rt: bool = False
    ) -> int:
        da, periods, judged = _rate_audit(
            np.array(u),
            np.array(t_ms, dtype=np.int64) * ms,
            np.array(states),
            0.001,
            sto=sto,
            realtime=rt,
        )
        return int(np.sum((np.abs(da) > 0.02 * periods + 1e-9) & judged))

    # two steps in one period, and one in one: enabled, then in a quick stop
    u, t = [0.10, 0.14, 0.12], [0, 1, 2]
    assert violations(u, t, [on, on, on]) == 1
    assert violations(u, t, [on, on, on], rt=True) == 1
    assert violations([0.14, 0.10, 0.06], t, [on, quick, quick]) == 2
    # realtime: a stopping drive's report, read periods late, is not judged
    assert violations([0.14, 0.10, 0.06], t, [on, quick, quick], rt=True) == 0
    assert violations([0.173, 0.113, 0.0], [0, 0, 3], [on, fault, fault], sto=False, rt=True) == 0
    # ... nor is what follows it while the drive stays stopped; a re-enabled one is
    assert violations([0.0, 0.0, 0.06], t, [fault, fault, on], rt=True) == 1
    # while ENABLED, an answer read late and the cycle's own share a log time: judged as
    # a period apart
    assert violations([0.10, 0.12, 0.14], [0, 1, 1], [on, on, on], rt=True) == 0
    assert violations([0.10, 0.12, 0.16], [0, 1, 1], [on, on, on], rt=True) == 1
    # a torque taken off at once in FAULT by a drive whose stop mode is STO; not while
    # ENABLED, not in a quick stop (it ramps), not under SS1 (it ramps)
    assert violations([0.2, 0.0], [0, 1], [on, fault]) == 0
    assert violations([0.2, 0.0], [0, 1], [on, on]) == 1
    assert violations([0.2, 0.0], [0, 1], [on, quick]) == 1
    assert violations([0.2, 0.0], [0, 1], [on, fault], sto=False) == 1
    assert violations([0.2, 0.1], [0, 1], [on, fault]) == 1  # not to zero: a step
