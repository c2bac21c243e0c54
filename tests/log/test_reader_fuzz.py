"""Arbitrary bytes in a topic never crash its columnar reader: whatever protobuf does
not decode is counted as damaged, and the reader agrees with its per-message reference
(a log written by another tool, or damaged on disk, is bad input, not a crash)."""

from __future__ import annotations

import struct
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from exo_hil.log import can as can_channel
from exo_hil.log import controller as controller_channel
from exo_hil.log import joints as joints_channel
from exo_hil.log import timing as timing_channel
from exo_hil.log import wire
from exo_hil.log.file import SessionLog
from tests.log.streaming import streamed


def _field(number: int, kind: int, value: int, body: bytes) -> bytes:
    if kind == wire.VARINT:
        return wire.tag(number, kind) + wire.varint(value)
    if kind == wire.I64:
        return wire.tag(number, kind) + struct.pack("<Q", value)
    return wire.tag(number, wire.LEN) + wire.varint(len(body)) + body


# protobuf-shaped messages: fields of the schemas' numbers, any wire type, nested
# messages (joints, info entries, frames) of the same kind, and plain noise; most
# decode, many as other layouts than the writers'
leaf = st.builds(
    _field,
    st.integers(1, 11),
    st.sampled_from([wire.VARINT, wire.I64, wire.LEN]),
    st.integers(0, 2**64 - 1),
    st.binary(max_size=10),
)
nested = st.builds(
    lambda number, fields: _field(number, wire.LEN, 0, b"".join(fields)),
    st.integers(1, 5),
    st.lists(leaf, max_size=6),
)
# and the shortest messages: empty, and one empty sub-message of each number
shortest = st.sampled_from([b""] + [_field(n, wire.LEN, 0, b"") for n in range(1, 6)])
wire_bytes = st.one_of(
    shortest,
    st.lists(st.one_of(leaf, nested, shortest), max_size=8).map(b"".join),
    st.binary(max_size=30),
)


def _log(topic: str, messages: list[bytes]) -> SessionLog:
    log = SessionLog(path=Path("x.mcap"))
    log._raw[topic] = [(i, m) for i, m in enumerate(messages)]
    return log


def _same(a: Any, b: Any) -> None:
    for name, x in vars(b).items():
        y = getattr(a, name)
        if isinstance(x, np.ndarray):
            assert x.shape == y.shape and x.tobytes() == y.tobytes(), name
        elif isinstance(x, dict):
            assert x.keys() == y.keys(), name
            for k in x:
                assert x[k].tobytes() == y[k].tobytes(), (name, k)
        else:
            assert x == y, name


READERS: dict[str, tuple[str, Callable[[SessionLog], Any], Callable[[SessionLog], Any]]] = {
    "joints": (
        joints_channel.STATES,
        lambda log: joints_channel.read(log, joints_channel.STATES),
        lambda log: joints_channel.read_reference(log, joints_channel.STATES),
    ),
    "controller": (
        controller_channel.TOPIC,
        controller_channel.read,
        controller_channel.read_reference,
    ),
    "timing": (timing_channel.TOPIC, timing_channel.read, timing_channel.read_reference),
}


@settings(max_examples=300, deadline=None)
@given(
    which=st.sampled_from(sorted(READERS)),
    messages=st.lists(wire_bytes, max_size=12).flatmap(
        lambda ms: st.permutations(ms + ms[:3])  # repeats: the same layout again
    ),
)
def test_arbitrary_bytes_are_damaged_messages_not_a_crash(
    which: str, messages: list[bytes]
) -> None:
    topic, read, reference = READERS[which]
    fast_log, ref_log = _log(topic, messages), _log(topic, messages)
    _same(read(fast_log), reference(ref_log))
    assert fast_log.undecodable == ref_log.undecodable


@settings(max_examples=300, deadline=None)
@given(messages=st.lists(wire_bytes, max_size=12))
def test_arbitrary_bytes_on_can_are_not_a_crash(messages: list[bytes]) -> None:
    cols_log, ref_log = _log(can_channel.TOPIC, messages), _log(can_channel.TOPIC, messages)
    cols = can_channel.columns(cols_log)
    ref = can_channel.read(ref_log)
    assert cols.count == len(ref) and can_channel.fields_of(cols) == [
        (t % 2**64, *rest) for t, *rest in ref
    ]
    assert cols_log.undecodable == ref_log.undecodable
    batched = can_channel.columns(streamed(messages, can_channel.reader, 1))
    assert batched.count == cols.count
