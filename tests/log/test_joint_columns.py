"""The columnar ``foxglove.JointStates`` reader gives exactly what the per-message
reference gives (times, names, every value bit for bit, the damaged and the
other-joint-count messages counted alike), over stamps whose varints change length,
messages another writer laid out, repeated fields and damaged messages."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from types import ModuleType

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from exo_hil.log import joints as joints_channel
from exo_hil.log import wire
from exo_hil.log.file import SessionLog
from exo_hil.log.schema import message_class
from tests.log.streaming import BATCHES, streamed

DAMAGED = b"\x0a\x7f\x01"
doubles = st.floats(allow_nan=True, allow_infinity=True, width=64)
TOPIC = joints_channel.STATES


def _cls() -> object:
    return message_class(joints_channel.SCHEMA_NAME, joints_channel.schema_data())


def _runtime(t_ns: int, names: list[str], values: list[float]) -> bytes:
    cls = _cls()
    m = cls()  # type: ignore[operator]
    m.timestamp.seconds, m.timestamp.nanos = divmod(t_ns, 1_000_000_000)
    for k, name in enumerate(names):
        m.joints.add(
            name=name, position=values[3 * k], velocity=values[3 * k + 1], effort=values[3 * k + 2]
        )
    return bytes(m.SerializeToString())


def _log(messages: list[bytes]) -> SessionLog:
    log = SessionLog(path=Path("x.mcap"))
    log._raw[TOPIC] = [(i, m) for i, m in enumerate(messages)]
    return log


def _agree(messages: list[bytes]) -> None:
    fast_log, ref_log = _log(messages), _log(messages)
    fast = joints_channel.read(fast_log, TOPIC)
    ref = joints_channel.read_reference(ref_log, TOPIC)
    assert np.array_equal(fast.t_ns, ref.t_ns) and fast.names == ref.names
    for kind in ("position", "velocity", "effort"):
        a, b = getattr(fast, kind), getattr(ref, kind)
        assert a.shape == b.shape and a.tobytes() == b.tobytes(), kind
    assert fast_log.undecodable == ref_log.undecodable
    for batch in BATCHES:  # as read_log streams it: the same, batch by batch
        log = streamed(messages, joints_channel.reader(TOPIC), batch)
        got = joints_channel.read(log, TOPIC)
        assert np.array_equal(got.t_ns, ref.t_ns) and got.names == ref.names, batch
        for kind in ("position", "velocity", "effort"):
            a, b = getattr(got, kind), getattr(ref, kind)
            assert a.shape == b.shape and a.tobytes() == b.tobytes(), (kind, batch)
        assert log.undecodable == ref_log.undecodable, batch


@settings(max_examples=150, deadline=None)
@given(
    names=st.lists(st.sampled_from(["hip", "knee", "ankle", "a"]), min_size=0, max_size=4),
    data=st.data(),
)
def test_the_columnar_reader_agrees_with_the_reference(
    names: list[str], data: st.DataObject
) -> None:
    enc = joints_channel.JointStatesEncoder(names)
    messages: list[bytes] = []
    for _ in range(data.draw(st.integers(0, 30))):
        kind = data.draw(st.sampled_from(["steady"] * 6 + ["fewer", "damaged", "runtime"]))
        # epoch-like times and small ones: the stamp's varints change length
        t_ns = data.draw(st.one_of(st.integers(0, 2**20), st.integers(0, 2**63 - 1)))
        joint_names = names[:-1] if kind == "fewer" else names
        values = data.draw(
            st.lists(doubles, min_size=3 * len(joint_names), max_size=3 * len(joint_names))
        )
        if kind == "damaged":
            messages.append(DAMAGED)
        elif kind == "runtime":
            messages.append(_runtime(t_ns, joint_names, values))
        else:
            e = enc if kind == "steady" else joints_channel.JointStatesEncoder(joint_names)
            messages.append(
                e.encode(wire.timestamp(1, t_ns), values[0::3], values[1::3], values[2::3])
            )
    _agree(messages)


def test_a_joint_written_with_a_value_twice_is_read_as_protobuf_reads_it() -> None:
    enc = joints_channel.JointStatesEncoder(["knee"])
    good = enc.encode(wire.timestamp(1, 7), [1.0], [2.0], [3.0])
    # the joint again, its position written a second time (protobuf keeps the last)
    joint = good[good.index(b"\x12") + 2 :] + wire.double_field(2, 9.0)
    twice = wire.timestamp(1, 7) + wire.tag(2, wire.LEN) + wire.varint(len(joint)) + joint
    series = joints_channel.read(_log([good, twice, good]), TOPIC)
    assert series.position[:, 0].tolist() == [1.0, 9.0, 1.0]
    _agree([good, twice, good])


def test_a_session_is_parsed_by_protobuf_once_per_stamp_layout(
    count_parses: Callable[[ModuleType], list[int]],
) -> None:
    parsed = count_parses(joints_channel)
    enc = joints_channel.JointStatesEncoder(["hip", "knee"])
    t0 = 1_766_300_000_000_000_000 + 1_000_000  # nanos of 7 bits and more: one varint length
    messages = [
        enc.encode(wire.timestamp(1, t0 + 1000 * i), [i, 0.0], [1.0, i], [0.5, 0.5])
        for i in range(300)
    ]
    series = joints_channel.read(_log(messages), TOPIC)
    assert series.position[:, 0].tolist() == list(range(300))
    assert len(parsed) == 1


def test_a_stamp_of_the_same_length_that_does_not_parse_is_damaged() -> None:
    """The stamp's varints may change value, not shape: an unterminated varint in a
    stamp of the usual length makes the message undecodable, as protobuf finds."""
    enc = joints_channel.JointStatesEncoder(["knee"])
    good = enc.encode(wire.timestamp(1, 5_000_000_123), [1.0], [2.0], [3.0])
    assert good[:6] == bytes([0x0A, 0x04, 0x08, 0x05, 0x10, 0x7B])  # seconds 5, nanos 123
    # the seconds' varint runs on into the nanos' tag: 0x7B is then no field of a stamp
    broken = good[:3] + b"\x85" + good[4:]
    assert len(broken) == len(good)
    log = _log([good, broken, good])
    series = joints_channel.read(log, TOPIC)
    assert series.position[:, 0].tolist() == [1.0, 1.0]
    assert log.undecodable == {TOPIC: 1}
    _agree([good, broken, good])


def test_joints_without_values_in_a_short_message_agree() -> None:
    """Another writer's message whose joints have no value fields (protobuf's zeros):
    shorter than one number, it is read as zeros, not an index past its end."""
    bare = wire.tag(2, wire.LEN) + wire.varint(0)  # one joint, no name, no values
    named = wire.tag(2, wire.LEN) + wire.varint(5) + wire.string_field(1, "hip")
    _agree([bare, bare, bare])
    _agree([named, named, bare])
    series = joints_channel.read(_log([named, named]), TOPIC)
    assert series.names == ["hip"] and series.position.tolist() == [[0.0], [0.0]]
