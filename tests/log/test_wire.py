"""Hand-serialised messages decode with the protobuf runtime to the values written.

Every hot channel is serialised without protobuf objects (:mod:`exo_hil.log.wire`);
the runtime, with the schema stored in the log (Foxglove's own published classes
for the foxglove schemas), must read back exactly the values given.
"""

from __future__ import annotations

import math

import pytest
from foxglove_schemas_protobuf.JointStates_pb2 import JointStates
from foxglove_schemas_protobuf.Log_pb2 import Log
from hypothesis import given, settings
from hypothesis import strategies as st

from exo_hil.log import can as can_channel
from exo_hil.log import controller as controller_channel
from exo_hil.log import drives as drives_channel
from exo_hil.log import events as events_channel
from exo_hil.log import joints as joints_channel
from exo_hil.log import robot as robot_channel
from exo_hil.log import timing as timing_channel
from exo_hil.log import wire
from exo_hil.log.schema import ProtoSyntaxError, message_class, parse_proto, project_schema

doubles = st.floats(allow_nan=True, allow_infinity=True, width=64)
times = st.integers(0, 2**63 - 1)
names = st.text(st.characters(codec="utf-8", exclude_categories=("Cs",)), min_size=1, max_size=12)


def _same(a: float, b: float) -> bool:
    """Equal as doubles (NaN equals NaN, -0.0 keeps its sign)."""
    return (math.isnan(a) and math.isnan(b)) or (
        a == b and math.copysign(1, a) == math.copysign(1, b)
    )


@settings(max_examples=60, deadline=None)
@given(
    data=st.data(),
    joint_names=st.lists(names, min_size=1, max_size=7, unique=True),
    t_ns=times,
)
def test_joint_states_decode_as_foxglove_joint_states(
    data: st.DataObject, joint_names: list[str], t_ns: int
) -> None:
    n = len(joint_names)
    p, v, e = (data.draw(st.lists(doubles, min_size=n, max_size=n)) for _ in range(3))
    raw = joints_channel.JointStatesEncoder(joint_names).encode(wire.timestamp(1, t_ns), p, v, e)
    msg = JointStates.FromString(raw)  # Foxglove's published class, not ours
    assert msg.timestamp.seconds * 1_000_000_000 + msg.timestamp.nanos == t_ns
    assert [j.name for j in msg.joints] == joint_names
    for j, a, b, c in zip(msg.joints, p, v, e, strict=True):
        assert _same(j.position, a) and _same(j.velocity, b) and _same(j.effort, c)
        assert j.acceleration == 0.0


@settings(max_examples=40, deadline=None)
@given(
    t_ns=times,
    level=st.sampled_from(sorted(events_channel.LEVELS)),
    message=st.text(max_size=80),
    name=st.text(max_size=12),
)
def test_events_decode_as_foxglove_log(t_ns: int, level: str, message: str, name: str) -> None:
    msg = Log.FromString(events_channel.encode(t_ns, level, message, name))
    assert msg.timestamp.seconds * 1_000_000_000 + msg.timestamp.nanos == t_ns
    assert msg.level == events_channel.LEVELS[level]
    assert Log.Level.Name(msg.level) == level.upper()
    assert (msg.message, msg.name) == (message, name)


def test_an_unknown_event_level_is_refused() -> None:
    with pytest.raises(ValueError, match="expected one of debug"):
        events_channel.encode(0, "loud", "x")


frame = st.tuples(
    times,
    st.integers(0, 2**29 - 1),
    st.booleans(),
    st.booleans(),
    st.booleans(),
    st.booleans(),
    st.booleans(),
    st.binary(max_size=64),
    st.booleans(),
)


@settings(max_examples=60, deadline=None)
@given(frames=st.lists(frame, max_size=30))
def test_can_batches_decode_frame_by_frame(
    frames: list[tuple[int, int, bool, bool, bool, bool, bool, bytes, bool]],
) -> None:
    batch = can_channel.CanBatch()
    for f in frames:
        batch.add(*f)
    assert batch.count == len(frames)
    raw = batch.take()
    assert batch.count == 0 and batch.take() == b""
    cls = message_class(can_channel.SCHEMA_NAME, can_channel.schema_data())
    got = cls.FromString(raw).frames
    assert len(got) == len(frames)
    for g, (t, ident, ext, fd, brs, err, rx, data, foreign) in zip(got, frames, strict=True):
        assert (g.timestamp_ns, g.id, g.extended, g.fd, g.brs, g.error) == (
            t,
            ident,
            ext,
            fd,
            brs,
            err,
        )
        assert g.direction == (0 if rx else 1) and g.sender == (1 if foreign else 0)
        assert g.data == data


info_value = st.one_of(
    doubles, st.lists(doubles, min_size=1, max_size=30), st.text(min_size=1, max_size=10)
)


@settings(max_examples=60, deadline=None)
@given(
    cycle=st.integers(0, 2**40),
    phase=st.sampled_from(["startup", "move", "run", "ramp"]),
    law=st.text(max_size=8),
    solve=doubles,
    info=st.dictionaries(st.text(min_size=1, max_size=10), info_value, max_size=8),
)
def test_controller_messages_decode_to_their_fields(
    cycle: int, phase: str, law: str, solve: float, info: dict[str, object]
) -> None:
    enc = controller_channel.ControllerEncoder()
    raw = enc.encode(cycle, phase, law, solve, info)
    assert enc.encode(cycle, phase, law, solve, info) == raw  # the caches change nothing
    rec = controller_channel.record(5, raw)
    assert (rec.cycle, rec.phase, rec.controller) == (cycle, phase, law)
    assert _same(rec.solve_time_s, solve)
    # the numbers first, then the texts, each in the controller's order
    texts = [k for k, v in info.items() if isinstance(v, str)]
    assert list(rec.info) == [k for k in info if k not in texts] + texts
    for key, value in info.items():
        if isinstance(value, str):
            assert rec.info[key] == value
        else:
            expected = value if isinstance(value, list) else [value]
            got = rec.info[key]
            assert isinstance(got, list) and len(got) == len(expected)
            assert all(_same(a, b) for a, b in zip(got, expected, strict=True))


def _check_controller(raw: bytes, info: dict[str, object]) -> None:
    rec = controller_channel.record(5, raw)
    texts = [k for k, v in info.items() if isinstance(v, str)]
    assert list(rec.info) == [k for k in info if k not in texts] + texts
    for key, value in info.items():
        if isinstance(value, str):
            assert rec.info[key] == value
            continue
        expected = value if isinstance(value, list) else [value]
        got = rec.info[key]
        assert isinstance(got, list) and len(got) == len(expected)
        assert all(_same(a, b) for a, b in zip(got, expected, strict=True))


@settings(max_examples=60, deadline=None)
@given(
    keys=st.lists(st.text(min_size=1, max_size=6), min_size=1, max_size=6, unique=True),
    data=st.data(),
)
def test_one_encoder_follows_an_info_whose_kinds_and_lengths_change(
    keys: list[str], data: st.DataObject
) -> None:
    """The same keys every cycle, but a vector grows while another shrinks (the same
    count of numbers), a number becomes a vector or a text: every message still
    decodes to its own cycle's values (no layout of an earlier cycle is reused)."""
    enc = controller_channel.ControllerEncoder()
    value = st.one_of(
        doubles, st.lists(doubles, min_size=0, max_size=4), st.sampled_from(["a", "bb"])
    )
    for cycle in range(6):
        info = {k: data.draw(value) for k in keys}
        _check_controller(enc.encode(cycle, "run", "mfacc", 0.0, info), info)


counters = st.lists(st.integers(0, 2**32 - 1), max_size=8)


@settings(max_examples=40, deadline=None)
@given(
    cycle=st.integers(0, 2**40),
    nodes=st.lists(st.integers(0, 127), max_size=8),
    states=st.lists(
        st.sampled_from(["?", "SWITCH_ON_DISABLED", "OPERATION_ENABLED", "FAULT"]), max_size=8
    ),
    faults=counters,
    command=counters,
    rejected=st.integers(0, 2**40),
    clamped=counters,
    drive_clamps=counters,
    drive_rejects=counters,
)
def test_drives_messages_decode_to_their_fields(
    cycle: int,
    nodes: list[int],
    states: list[str],
    faults: list[int],
    command: list[int],
    rejected: int,
    clamped: list[int],
    drive_clamps: list[int],
    drive_rejects: list[int],
) -> None:
    raw = drives_channel.encode(
        cycle,
        drives_channel.static_part(nodes, states, faults),
        command,
        rejected,
        clamped=clamped,
        drive_clamps=drive_clamps,
        drive_rejects=drive_rejects,
    )
    rec = drives_channel.record(3, raw)
    assert (rec.cycle, rec.node, rec.state, rec.faults) == (cycle, nodes, states, faults)
    assert (rec.command_counter, rec.rejected) == (command, rejected)
    assert (rec.clamped, rec.drive_clamps, rec.drive_rejects) == (
        clamped,
        drive_clamps,
        drive_rejects,
    )


@settings(max_examples=40, deadline=None)
@given(
    cycle=st.integers(0, 2**40),
    phase=st.sampled_from(["startup", "move", "run", "ramp"]),
    cycle_s=doubles,
    jitter_s=doubles,
    overruns=st.integers(0, 2**40),
    parts=st.tuples(doubles, doubles, doubles, doubles),
    cpu_s=doubles,
)
def test_timing_messages_decode_to_their_fields(
    cycle: int,
    phase: str,
    cycle_s: float,
    jitter_s: float,
    overruns: int,
    parts: tuple[float, float, float, float],
    cpu_s: float,
) -> None:
    encoder = timing_channel.TimingEncoder()
    raw = encoder.encode(cycle, phase, cycle_s, jitter_s, overruns, parts, cpu_s)
    m = message_class(timing_channel.SCHEMA_NAME, timing_channel.schema_data()).FromString(raw)
    assert (m.cycle, m.phase, m.overruns) == (cycle, phase, overruns)
    assert _same(m.cycle_time_s, cycle_s) and _same(m.jitter_s, jitter_s)
    decoded = (m.read_s, m.control_s, m.slot_s, m.log_s)
    assert all(map(_same, decoded, parts)), (decoded, parts)
    assert _same(m.cpu_s, cpu_s)


def test_the_robot_description_is_a_string_message() -> None:
    cls = message_class(robot_channel.SCHEMA_NAME, robot_channel.schema_data())
    assert cls.FromString(robot_channel.encode("<robot name='x'/>")).data == "<robot name='x'/>"


@pytest.mark.parametrize("value", [0, 1, 127, 128, 300, 2**32, 2**64 - 1])
def test_varints_are_protobufs(value: int) -> None:
    cls = message_class(drives_channel.SCHEMA_NAME, drives_channel.schema_data())
    assert list(cls.FromString(wire.packed_uints(7, [value, 1])).clamped) == [value, 1]


@pytest.mark.parametrize("module", ["can", "controller", "drives", "timing", "robot"])
def test_every_proto_source_gives_its_descriptor(module: str) -> None:
    from google.protobuf import descriptor_pb2

    fds = descriptor_pb2.FileDescriptorSet.FromString(project_schema(module))
    (file,) = fds.file
    assert file.package == "exo_hil" and file.syntax == "proto3"
    assert file.name == f"exo_hil/{module}.proto"
    for msg in file.message_type:
        numbers = [f.number for f in msg.field]
        assert len(set(numbers)) == len(numbers) and all(n > 0 for n in numbers)


def test_the_can_schema_has_every_field_of_a_frame() -> None:
    cls = message_class("exo_hil.CanFrame", can_channel.schema_data())
    fields = {f.name: f.number for f in cls.DESCRIPTOR.fields}
    assert fields == {
        "timestamp_ns": 1, "id": 2, "extended": 3, "fd": 4, "brs": 5, "error": 6,
        "direction": 7, "sender": 8, "data": 9,
    }  # fmt: skip
    enums = {
        e.name: [v.name for v in e.values] for e in cls.DESCRIPTOR.file.enum_types_by_name.values()
    }
    assert enums == {"CanDirection": ["RX", "TX"], "CanSender": ["OWN", "FOREIGN"]}


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ('syntax = "proto2";', "proto3"),
        ("message A { int32 x = 1 }", "expected ';'"),
        ("service S {}", "expected syntax, package, enum or message"),
        ("message A { int32 x = 1;", "unexpected end of file"),
    ],
)
def test_a_proto_outside_the_subset_is_refused_in_one_line(text: str, message: str) -> None:
    with pytest.raises(ProtoSyntaxError, match=message):
        parse_proto("bad.proto", text)


@settings(max_examples=200, deadline=None)
@given(values=st.lists(st.integers(0, 2**64 - 1), min_size=1, max_size=6))
def test_every_varint_decodes_as_the_protobuf_runtime_reads_it(values: list[int]) -> None:
    cls = message_class(drives_channel.SCHEMA_NAME, drives_channel.schema_data())
    assert list(cls.FromString(wire.packed_uints(7, values)).clamped) == values


_EDGES = sorted({0, 2**64 - 1} | {2**k + d for k in range(1, 64) for d in (-1, 0, 1)})


@pytest.mark.parametrize("value", _EDGES)
def test_every_varint_is_the_protobuf_runtimes_own_bytes(value: int) -> None:
    """Golden bytes: each length's branch (one to five bytes without a loop, more
    with it) writes what the protobuf runtime writes, at both ends of every length."""
    from google.protobuf.internal.encoder import _VarintBytes

    assert wire.varint(value) == _VarintBytes(value)


@pytest.mark.parametrize("value", [-1, -200, 2**64])
def test_a_varint_out_of_range_is_refused(value: int) -> None:
    with pytest.raises(ValueError, match="expected an integer of 0 to 2"):
        wire.varint(value)


@settings(max_examples=100, deadline=None)
@given(stamps=st.lists(st.tuples(st.integers(1, 3), times), min_size=1, max_size=8))
def test_timestamps_decode_when_the_seconds_repeat_or_change(
    stamps: list[tuple[int, int]],
) -> None:
    # the seconds' field is kept from the last call of a field number: stamps of one
    # second, of another and of another field in turn must each read back as given
    base = stamps[0][1]
    for number, t_ns in stamps + [(n, base + k) for n, k in ((1, 1), (1, 10**9), (2, 5))]:
        raw = wire.timestamp(number, t_ns)
        assert raw[0] == number << 3 | wire.LEN and raw[1] == len(raw) - 2
        stamp = JointStates.FromString(b"\x0a" + raw[1:]).timestamp  # as field 1
        assert stamp.seconds * 10**9 + stamp.nanos == t_ns


@pytest.mark.parametrize("kind", ["position", "velocity", "effort"])
def test_joint_values_of_another_count_than_the_joints_are_refused(kind: str) -> None:
    values = {"position": [1.0, 2.0], "velocity": [3.0, 4.0], "effort": [5.0, 6.0]}
    values[kind] = [1.0, 2.0, 3.0]
    encoder = joints_channel.JointStatesEncoder(["a", "b"])
    with pytest.raises(ValueError, match=f"JointStates {kind}: expected 2 values, got 3"):
        encoder.encode(b"", values["position"], values["velocity"], values["effort"])


def test_joint_values_may_be_arrays_lists_tuples_or_iterables() -> None:
    import numpy as np

    encoder = joints_channel.JointStatesEncoder(["a", "b"])
    raw = encoder.encode(
        wire.timestamp(1, 7), np.array([1.0, 2.0]), (3.0, 4.0), iter(np.float32([5.0, 6.0]))
    )
    msg = JointStates.FromString(raw)
    got = [(j.position, j.velocity, j.effort) for j in msg.joints]
    assert got == [(1.0, 3.0, 5.0), (2.0, 4.0, 6.0)]
