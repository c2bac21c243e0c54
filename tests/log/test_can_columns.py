"""The columnar ``/can`` reader gives every frame :func:`exo_hil.log.can.read` gives,
field for field and in order, and counts damaged messages once between the two, over
batches of random frames, messages another writer laid out (the protobuf runtime
omits the zero fields), repeated fields and damaged messages."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from types import ModuleType

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from exo_hil.log import can as can_channel
from exo_hil.log import wire
from exo_hil.log.file import SessionLog
from exo_hil.log.schema import message_class
from tests.log.streaming import BATCHES, streamed

DAMAGED = b"\x0a\x7f\x01"

frame = st.tuples(
    st.integers(0, 2**63 - 1),  # time
    st.sampled_from([0x000, 0x080, 0x181, 0x182, 0x201, 0x7FF, 0x1FFFFFFF]),
    st.booleans(),  # extended
    st.booleans(),  # fd
    st.booleans(),  # brs
    st.booleans(),  # error
    st.booleans(),  # rx
    st.binary(max_size=64),
    st.booleans(),  # foreign
)


def _runtime(frames: list[tuple[int, int, bool, bool, bool, bool, bool, bytes, bool]]) -> bytes:
    cls = message_class(can_channel.SCHEMA_NAME, can_channel.schema_data())
    m = cls()
    for t, ident, ext, fd, brs, err, rx, data, foreign in frames:
        m.frames.add(
            timestamp_ns=t,
            id=ident,
            extended=ext,
            fd=fd,
            brs=brs,
            error=err,
            direction=0 if rx else 1,
            sender=1 if foreign else 0,
            data=data,
        )
    return bytes(m.SerializeToString())


def _log(messages: list[bytes]) -> SessionLog:
    log = SessionLog(path=Path("x.mcap"))
    log._raw[can_channel.TOPIC] = [(i, m) for i, m in enumerate(messages)]
    return log


def _agree(messages: list[bytes]) -> None:
    cols_log, ref_log = _log(messages), _log(messages)
    cols = can_channel.columns(cols_log)
    ref = can_channel.read(ref_log)
    assert cols.count == len(ref)
    for k, (t, ident, ext, fd, brs, err, rx, data) in enumerate(ref):
        n = int(cols.length[k])
        got = (
            int(cols.t_ns[k]) % 2**64,
            int(cols.ident[k]),
            bool(cols.extended[k]),
            bool(cols.fd[k]),
            bool(cols.brs[k]),
            bool(cols.error[k]),
            bool(cols.rx[k]),
            cols.payload[k, :n].tobytes(),
        )
        assert got == (t, ident, ext, fd, brs, err, rx, data), k
        assert not cols.payload[k, n:].any()
    foreign = [bool(f) for f in cols.foreign]
    assert sum(foreign) == len(can_channel.foreign(ref_log))
    assert cols_log.undecodable == ref_log.undecodable
    # counted once between the two readers, whichever reads first
    assert len(can_channel.read(cols_log)) == len(ref)
    can_channel.columns(ref_log)
    assert cols_log.undecodable == ref_log.undecodable
    for batch in BATCHES:  # as read_log streams it: the same, batch by batch
        log = streamed(messages, can_channel.reader, batch)
        got = can_channel.columns(log)
        assert got.count == cols.count, batch
        for name in ("t_ns", "ident", "extended", "fd", "brs", "error", "rx", "foreign", "length"):
            assert np.array_equal(getattr(got, name), getattr(cols, name)), (name, batch)
        # padded to the longest payload of the log, not of a batch
        assert got.payload.shape == cols.payload.shape, batch
        assert np.array_equal(got.payload, cols.payload), batch
        assert log.undecodable == ref_log.undecodable, batch


@settings(max_examples=150, deadline=None)
@given(data=st.data())
def test_the_columnar_reader_agrees_with_read(data: st.DataObject) -> None:
    kinds = data.draw(st.lists(frame, min_size=1, max_size=6))
    messages: list[bytes] = []
    for _ in range(data.draw(st.integers(0, 30))):
        kind = data.draw(st.sampled_from(["steady"] * 5 + ["other", "swap", "damaged", "runtime"]))
        if kind == "damaged":
            messages.append(DAMAGED)
            continue
        frames = data.draw(st.lists(frame, max_size=4)) if kind == "other" else kinds
        if kind == "swap" and 0x80 <= kinds[0][1] < 0x4000:
            # another id of the same varint length: the same message length, another layout
            other = 0x182 if kinds[0][1] == 0x181 else 0x181
            frames = [(kinds[0][0], other, *kinds[0][2:]), *kinds[1:]]
        # the times and payloads change every batch (the bytes a skeleton leaves free)
        frames = [
            (
                data.draw(st.integers(0, 2**64 - 1)),
                *f[1:7],
                bytes(data.draw(st.binary(min_size=len(f[7]), max_size=len(f[7])))),
                f[8],
            )
            for f in frames
        ]
        if kind == "runtime":
            messages.append(_runtime(frames))
            continue
        batch = can_channel.CanBatch()
        for t, ident, ext, fd, brs, err, rx, payload, foreign in frames:
            batch.add(t, ident, ext, fd, brs, err, rx, payload, foreign)
        messages.append(batch.take())
    _agree(messages)


def test_a_field_written_twice_is_read_as_protobuf_reads_it() -> None:
    batch = can_channel.CanBatch()
    batch.add(5, 0x181, False, False, False, False, True, b"\x01\x02")
    good = batch.take()
    # the frame again, its id written a second time (protobuf keeps the last)
    body = good[2:] + wire.uint_field(2, 0x182)
    twice = wire.tag(1, wire.LEN) + wire.varint(len(body)) + body
    cols = can_channel.columns(_log([good, twice, good]))
    assert cols.ident.tolist() == [0x181, 0x182, 0x181]
    _agree([good, twice, good])


def test_a_session_batch_is_parsed_by_protobuf_once(
    count_parses: Callable[[ModuleType], list[int]],
) -> None:
    parsed = count_parses(can_channel)
    messages = []
    for i in range(100):
        batch = can_channel.CanBatch()
        batch.add(1000 * i, 0x201, False, True, True, False, False, bytes([i]) * 12)
        batch.add(1000 * i + 1, 0x080, False, False, False, False, False, b"")
        batch.add(1000 * i + 2, 0x181, False, True, True, False, True, bytes([i, 1]) * 6)
        messages.append(batch.take())
    cols = can_channel.columns(_log(messages))
    assert cols.count == 300 and cols.t_ns[::3].tolist() == [1000 * i for i in range(100)]
    assert np.array_equal(cols.payload[2::3, 0], np.arange(100))
    assert len(parsed) == 1
