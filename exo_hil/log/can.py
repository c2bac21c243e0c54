"""``/can``: ``exo_hil.CanFrames`` (``can.proto``): every frame the drive master saw,
the frames of :data:`BATCH_CYCLES` control cycles batched in one message (its log
time is that of its first frame); every frame keeps its own time,
id, flags (extended, FD, BRS, error), direction (rx/tx), sender (own/foreign) and
payload. The channel carries bytes only: frame layouts are the codec's business.

:class:`CanBatch` serialises frames by hand as they arrive (each frame's fields
after its time depend only on its id, flags, length and direction, and are built
once per such kind); :func:`read` gives them back as :data:`CanFields` tuples.
"""

from __future__ import annotations

import struct
from collections.abc import Iterator
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from exo_hil.log import skeleton, wire
from exo_hil.log.file import SessionLog
from exo_hil.log.messages import Messages, Packed
from exo_hil.log.schema import message_class, project_schema

TOPIC = "/can"
SCHEMA_NAME = "exo_hil.CanFrames"

#: control cycles per ``/can`` message (one SDK call and MCAP record for ten cycles'
#: frames, not one per cycle: measured 2.5 µs a call); a killed session loses these
#: few kilobytes beside its open chunk
BATCH_CYCLES = 10

#: (time ns, id, extended, fd, brs, error, rx, payload) of one ``/can`` frame
CanFields = tuple[int, int, bool, bool, bool, bool, bool, bytes]

_STAMP = struct.Struct("<BQ")  # the tag of timestamp_ns (fixed64, field 1) and its value
_DATA_TAG = wire.tag(9, wire.LEN)
_FRAME_TAG = wire.tag(1, wire.LEN)


def schema_data() -> bytes:
    """The FileDescriptorSet of ``can.proto``."""
    return project_schema("can")


def frame_head(
    ident: int, extended: bool, fd: bool, brs: bool, error: bool, rx: bool, foreign: bool
) -> bytes:
    """A frame's fields 2-8 (after its time, before its payload)."""
    return b"".join(
        (
            wire.uint_field(2, ident),
            wire.uint_field(3, extended),
            wire.uint_field(4, fd),
            wire.uint_field(5, brs),
            wire.uint_field(6, error),
            wire.uint_field(7, 0 if rx else 1),
            wire.uint_field(8, 1 if foreign else 0),
        )
    )


#: a frame's kind: (id, rx, payload length, extended, fd, brs, error, foreign)
FrameKey = tuple[int, bool, int, bool, bool, bool, bool, bool]


class CanBatch:
    """The frames of one batch, serialised as they are added.

    A frame is four parts: its key and length, its time, its fields 2-8 with the
    payload's key and length, and its payload. All but the time and the payload depend
    only on the frame's :data:`FrameKey`; they are built once per kind (:meth:`head`)
    and kept in :attr:`heads`, so a frame costs one dictionary look-up. The recorder's
    hot path appends to :attr:`parts` itself, with :attr:`stamp` (see :meth:`at`).
    """

    def __init__(self) -> None:
        #: the serialised parts of the frames so far
        self.parts: list[bytes] = []
        #: frame kind -> (key and length of the frame, fields 2-8 and payload key/length)
        self.heads: dict[FrameKey, tuple[bytes, bytes]] = {}
        self._t_ns = -1
        #: the time field of the frames added next (:meth:`at`)
        self.stamp = b""

    @property
    def count(self) -> int:
        """Frames in the batch."""
        return len(self.parts) // 4

    def at(self, t_ns: int) -> bytes:
        """The frames added next were seen at ``t_ns`` (ns); returns :attr:`stamp`."""
        if t_ns != self._t_ns:
            self._t_ns, self.stamp = t_ns, _STAMP.pack(0x09, t_ns)
        return self.stamp

    def head(self, key: FrameKey) -> tuple[bytes, bytes]:
        """The constant parts of a frame of kind ``key`` (built and kept once)."""
        head = self.heads.get(key)
        if head is None:
            ident, rx, length, extended, fd, brs, error, foreign = key
            fields = frame_head(ident, extended, fd, brs, error, rx, foreign)
            fields += _DATA_TAG + wire.varint(length)
            body = _STAMP.size + len(fields) + length
            head = self.heads[key] = (_FRAME_TAG + wire.varint(body), fields)
        return head

    def add(
        self,
        t_ns: int,
        ident: int,
        extended: bool,
        fd: bool,
        brs: bool,
        error: bool,
        rx: bool,
        data: bytes,
        foreign: bool = False,
    ) -> None:
        """Append one frame."""
        self.at(t_ns)
        key = (ident, bool(rx), len(data), extended, fd, brs, error, foreign)
        prefix, fields = self.heads.get(key) or self.head(key)
        self.parts += (prefix, self.stamp, fields, bytes(data))

    def take(self) -> bytes:
        """The batch's message; the batch is empty afterwards (:attr:`parts` is
        emptied in place: the recorder holds it)."""
        out = b"".join(self.parts)
        self.parts.clear()
        return out


def decode(data: bytes) -> object:
    """One message as an ``exo_hil.CanFrames`` object of the protobuf runtime."""
    return message_class(SCHEMA_NAME, schema_data()).FromString(data)


def read(log: SessionLog) -> list[CanFields]:
    """Every frame of ``/can`` in log order (cached per log; damaged messages are
    counted in ``log.undecodable``, once whether this or :func:`columns` reads)."""
    cached = log.cache.get("can_fields")
    if cached is not None:
        return cached  # type: ignore[no-any-return]
    if log.streamed(TOPIC):  # read with reader(): from the columns
        out = fields_of(columns(log))
    else:
        out = [_fields(f) for f in _frames(log, count=_first_count(log))]
    log.cache["can_fields"] = out
    return out


def fields_of(cols: CanColumns, rows: NDArray[np.intp] | None = None) -> list[CanFields]:
    """:data:`CanFields` of the frames of ``cols`` (those of ``rows``, if given), as
    :func:`read` gives them."""
    if rows is None:
        rows = np.arange(cols.count)
    fields = zip(
        (cols.t_ns[rows].astype(np.uint64)).tolist(),
        cols.ident[rows].tolist(),
        cols.extended[rows].tolist(),
        cols.fd[rows].tolist(),
        cols.brs[rows].tolist(),
        cols.error[rows].tolist(),
        cols.rx[rows].tolist(),
        cols.length[rows].tolist(),
        rows.tolist(),
        strict=True,
    )
    payload = cols.payload
    return [(*f, payload[row, :n].tobytes()) for *f, n, row in fields]  # type: ignore[misc]


@dataclass
class CanColumns:
    """Every frame of ``/can`` in log order, as one array per field (what
    :func:`read` gives as tuples)."""

    t_ns: NDArray[np.int64]  #: log time (a time beyond 2**63 - 1 ns wraps)
    ident: NDArray[np.int64]
    extended: NDArray[np.bool_]
    fd: NDArray[np.bool_]
    brs: NDArray[np.bool_]
    error: NDArray[np.bool_]
    rx: NDArray[np.bool_]
    foreign: NDArray[np.bool_]
    length: NDArray[np.int64]  #: payload length
    #: the payloads, zero-padded to the longest (frames, longest)
    payload: NDArray[np.uint8]

    @property
    def count(self) -> int:
        """Frames."""
        return len(self.t_ns)


def columns(log: SessionLog) -> CanColumns:
    """:class:`CanColumns` of ``/can`` (cached per log; damaged messages are counted in
    ``log.undecodable``, once whether this or :func:`read` reads).

    Columnar (:mod:`exo_hil.log.skeleton`): the batches of a steady session repeat
    the same frame kinds in the same order, so each batch layout's times and payloads
    are slices of its byte matrix; what no skeleton takes is parsed one message at a
    time, as :func:`read` does, which this agrees with frame for frame. A log read
    with :func:`reader` has the columns already."""
    cached = log.cache.get(_KEY)
    if cached is not None:
        return cached  # type: ignore[no-any-return]
    whole = Reader(log)
    whole.feed(log.packed(TOPIC))
    whole.finish()
    return whole.result()


def release(log: SessionLog) -> None:
    """Let go of the columns :func:`columns` keeps for ``log`` (what was computed from
    them stays). Of a log whose ``/can`` was streamed (:func:`reader`) they cannot be
    read again: :func:`columns` then raises the log's ``ValueError`` for a streamed
    topic; of any other log they are decoded anew."""
    log.cache.pop(_KEY, None)


def reader(log: SessionLog) -> Reader:
    """What :func:`~exo_hil.log.file.read_log` streams ``/can`` through."""
    return Reader(log)


#: where the columns are kept in ``log.cache``
_KEY = "can_columns"


class Reader:
    """:func:`columns`, batch by batch (a :class:`~exo_hil.log.file.TopicReader`)."""

    def __init__(self, log: SessionLog) -> None:
        self.log = log
        self.count = _first_count(log)  # the one reader of the log to count damage
        self.parts: list[CanColumns] = []

    def feed(self, messages: Packed) -> None:
        """Decode one batch of ``/can`` messages."""
        self.parts.append(_columns(self.log, messages, count=self.count))

    def take(self) -> CanColumns:
        """The columns of the batches fed since the last :meth:`take`, let go of here
        (a reader that reduces each batch as it comes keeps none of them)."""
        out = self.result()
        self.parts = []
        return out

    def result(self) -> CanColumns:
        """The columns of every batch fed."""
        if len(self.parts) == 1:
            return self.parts[0]
        parts = self.parts or [_columns(self.log, Messages().packed(), count=False)]
        longest = max(p.payload.shape[1] for p in parts)
        payload = np.zeros((sum(p.count for p in parts), longest), dtype=np.uint8)
        at = 0
        for p in parts:
            payload[at : at + p.count, : p.payload.shape[1]] = p.payload
            at += p.count
        join = np.concatenate
        return CanColumns(
            t_ns=join([p.t_ns for p in parts]),
            ident=join([p.ident for p in parts]),
            extended=join([p.extended for p in parts]),
            fd=join([p.fd for p in parts]),
            brs=join([p.brs for p in parts]),
            error=join([p.error for p in parts]),
            rx=join([p.rx for p in parts]),
            foreign=join([p.foreign for p in parts]),
            length=join([p.length for p in parts]),
            payload=payload,
        )

    def finish(self) -> None:
        """Keep the columns for :func:`columns`."""
        out = self.result()
        self.parts = [out]
        self.log.cache[_KEY] = out


def _columns(log: SessionLog, messages: Packed, *, count: bool) -> CanColumns:
    """:class:`CanColumns` of ``messages``; with ``count``, their damaged messages are
    counted in ``log.undecodable``."""
    cls = message_class(SCHEMA_NAME, schema_data())
    grouping = skeleton.group(messages, lambda data: _Batch.of(data, cls))
    alone = skeleton.parse_alone(grouping, messages, cls, lambda m: list(m.frames))
    which, sks = grouping.which, grouping.skeletons
    damaged = int((which == skeleton.DAMAGED).sum())
    if count and damaged:
        log.undecodable[TOPIC] = log.undecodable.get(TOPIC, 0) + damaged
    per_message = np.zeros(len(messages), dtype=np.int64)
    for s, sk in enumerate(sks):
        per_message[which == s] = len(sk.meta)
    for i, frames in alone.items():
        per_message[i] = len(frames)
    start = np.concatenate(([0], np.cumsum(per_message)[:-1])) if len(messages) else per_message
    total = int(per_message.sum())
    longest = max(
        [int(sk.meta[:, _LEN].max(initial=0)) for sk in sks]
        + [len(f.data) for frames in alone.values() for f in frames]
        + [0]
    )
    meta = np.zeros((total, len(_META)), dtype=np.int64)
    t_ns = np.zeros(total, dtype=np.int64)
    payload = np.zeros((total, longest), dtype=np.uint8)
    for s, (sk, matrix) in enumerate(zip(sks, grouping.matrices, strict=True)):
        rows = start[which == s][:, None] + np.arange(len(sk.meta))  # (messages, frames)
        meta[rows] = sk.meta
        stamps = np.ascontiguousarray(matrix[:, sk.t_at[:, None] + np.arange(8)])
        t_ns[rows] = stamps.view("<i8")[..., 0]
        for n in np.unique(sk.meta[:, _LEN]).tolist():
            if n:
                slots = np.flatnonzero(sk.meta[:, _LEN] == n)
                at = sk.data_at[slots][:, None] + np.arange(n)
                payload[rows[:, slots], :n] = matrix[:, at]
    for i, frames in alone.items():
        for k, f in enumerate(frames):
            row = int(start[i]) + k
            meta[row] = _frame_meta(f)
            t_ns[row] = np.uint64(f.timestamp_ns).astype(np.int64)
            payload[row, : len(f.data)] = np.frombuffer(f.data, dtype=np.uint8)
    out = CanColumns(
        t_ns=t_ns,
        ident=meta[:, _ID].copy(),
        extended=meta[:, _EXT] != 0,
        fd=meta[:, _FD] != 0,
        brs=meta[:, _BRS] != 0,
        error=meta[:, _ERR] != 0,
        rx=meta[:, _RX] != 0,
        foreign=meta[:, _SENDER] == 1,
        length=meta[:, _LEN].copy(),
        payload=payload,
    )
    return out


def _first_count(log: SessionLog) -> bool:
    """Whether this is the first reader of ``/can`` to count damaged messages."""
    first = not log.cache.get("can_counted")
    log.cache["can_counted"] = True
    return first


def _frame_meta(f: Any) -> list[int]:
    """A decoded frame's fields, in the order of :data:`_META`."""
    return [f.id, f.extended, f.fd, f.brs, f.error, f.direction == 0, f.sender, len(f.data)]


#: the columns of a frame's fields (:func:`_frame_meta`), and their indexes
_META = ("id", "extended", "fd", "brs", "error", "rx", "sender", "length")
_ID, _EXT, _FD, _BRS, _ERR, _RX, _SENDER, _LEN = range(len(_META))


@dataclass
class _Batch(skeleton.Skeleton):
    """One batch layout: per frame, its fields (:func:`_frame_meta`) and where its
    time and payload start."""

    meta: NDArray[np.int64]
    t_at: NDArray[np.int64]
    data_at: NDArray[np.int64]

    @classmethod
    def of(cls, data: bytes, message: Any) -> _Batch | None:
        """The layout of ``data``; None if protobuf does not decode it, it is not laid
        out as :class:`CanBatch` writes (each frame with its time and payload, every
        field once) or the walk does not find the frames protobuf found."""
        try:
            frames = message.FromString(data).frames
        except Exception:  # the runtime's DecodeError
            return None
        care = skeleton.care_for(data)
        t_at, data_at, data_end = [], [], []
        try:
            for number, kind, start, end in skeleton.fields(data, 0, len(data)):
                if (number, kind) != (1, wire.LEN):
                    return None
                frame = skeleton.once(skeleton.fields(data, start, end), _FRAME_FIELDS)
                if frame is None or 1 not in frame or 9 not in frame:
                    return None
                t_at.append(frame[1][2])
                data_at.append(frame[9][2])
                data_end.append(frame[9][3])
                care[frame[1][2] : frame[1][3]] = skeleton.FREE
                care[frame[9][2] : frame[9][3]] = skeleton.FREE
        except skeleton.Malformed:
            return None
        if len(frames) != len(t_at):
            return None
        for f, t, d, e in zip(frames, t_at, data_at, data_end, strict=True):
            if _STAMP.unpack_from(data, t - 1)[1] != f.timestamp_ns or data[d:e] != f.data:
                return None
        meta = np.array([_frame_meta(f) for f in frames], dtype=np.int64).reshape(-1, len(_META))
        return cls(care, meta, np.array(t_at, dtype=np.int64), np.array(data_at, dtype=np.int64))


#: the wire types of ``CanFrame``'s fields
_FRAME_FIELDS = {1: wire.I64, 9: wire.LEN, **{n: wire.VARINT for n in range(2, 9)}}


def foreign(log: SessionLog) -> list[CanFields]:
    """The frames of ``/can`` that another sender put on the bus (sender ``FOREIGN``)."""
    if log.streamed(TOPIC):  # read with reader(): from the columns
        cols = columns(log)
        return fields_of(cols, np.flatnonzero(cols.foreign))
    # a damaged message is :func:`read`'s to count
    return [_fields(f) for f in _frames(log, count=False) if f.sender == 1]


def _frames(log: SessionLog, *, count: bool) -> Iterator[Any]:
    """Every ``exo_hil.CanFrame`` of ``/can``, in log order."""
    cls = message_class(SCHEMA_NAME, schema_data())
    for _, msg in log.decoded(TOPIC, cls, count=count):
        yield from msg.frames


def _fields(f: Any) -> CanFields:
    """One decoded frame as :data:`CanFields`."""
    return (f.timestamp_ns, f.id, f.extended, f.fd, f.brs, f.error, f.direction == 0, f.data)
