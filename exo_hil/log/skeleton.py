"""Reading a channel's messages as byte matrices, one per layout ("skeleton").

The session writes the messages of a hot channel by hand (:mod:`exo_hil.log.wire`),
from constant parts and numbers of fixed width, so the messages of one layout are the
same bytes but for those numbers (and, on ``/can``, the payloads, of fixed length).
A reader parses one message of a layout with the protobuf runtime, walks its wire
format for where the free bytes are (:class:`Skeleton`), and takes every message
whose other bytes are the skeleton's as a row of one matrix: its tags and lengths are
then the skeleton's, so protobuf would parse it the same way (a fixed-width number
or a payload takes any bits, a varint of the same length any value), and its values
are slices of the matrix.

What no skeleton takes (a damaged message, another writer's layout, and every message
of a length once it has had :data:`TRIES` skeletons: texts that change every cycle)
is the reader's to parse one message at a time, as its reference reader does.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Generic, TypeVar

import numpy as np
from numpy.typing import NDArray

from exo_hil.log import wire
from exo_hil.log.messages import Packed

#: skeletons tried per message length before the rest of that length is left to the
#: reader's per-message path
TRIES = 8
#: :attr:`Grouping.which` of a message no skeleton took
ALONE = -1
#: ... of one that protobuf does not decode either (after :func:`parse_alone`)
DAMAGED = -2


class Malformed(Exception):
    """A message whose wire format a skeleton's walk does not accept."""


#: :attr:`Skeleton.care` of a byte every message of the layout shares
SAME = 0xFF
#: of a byte of a varint whose value may change but not its length (the varint's
#: continuation bits must be the skeleton's)
VARINT_BYTE = 0x80
#: of a byte of a fixed-width number or a payload: any bits
FREE = 0x00


@dataclass
class Skeleton:
    """What every message of one layout shares: ``care``, per byte of the message,
    the bits that must be the skeleton's (:data:`SAME`, :data:`VARINT_BYTE` or
    :data:`FREE`)."""

    care: NDArray[np.uint8]


def care_for(data: bytes) -> NDArray[np.uint8]:
    """A :attr:`Skeleton.care` of ``data`` with every byte :data:`SAME`, to free."""
    return np.full(len(data), SAME, dtype=np.uint8)


S = TypeVar("S", bound=Skeleton)


@dataclass
class Grouping(Generic[S]):
    """The messages of a topic by skeleton."""

    #: per message: the index of its skeleton, or :data:`ALONE`
    which: NDArray[np.int64]
    skeletons: list[S]
    #: per skeleton: the bytes of its messages, one row each, in log order
    matrices: list[NDArray[np.uint8]]


def group(messages: Packed, skeleton_of: Callable[[bytes], S | None]) -> Grouping[S]:
    """Group ``messages`` by skeleton; ``skeleton_of`` makes one from a message (None:
    it does not decode, or is not laid out as the channel's writer lays it out)."""
    which = np.full(len(messages), ALONE, dtype=np.int64)
    skeletons: list[S] = []
    matrices: list[NDArray[np.uint8]] = []
    for rows, matrix in messages.by_length.values():  # a view of the log's buffer
        left = np.ones(len(rows), dtype=bool)
        for _ in range(TRIES):
            if not left.any():
                break
            first = int(np.argmax(left))
            sk = skeleton_of(matrix[first].tobytes())
            if sk is None:
                left[first] = False  # the reader's, one message at a time
                continue
            same = left & _matches(matrix, sk.care, first)
            which[rows[same]] = len(skeletons)
            skeletons.append(sk)
            matrices.append(matrix if same.all() else matrix[same])
            left &= ~same
    return Grouping(which, skeletons, matrices)


T = TypeVar("T")


def parse_alone(
    grouping: Grouping[Any], messages: Packed, message: Any, take: Callable[[Any], T]
) -> dict[int, T]:
    """Parse with protobuf (the class ``message``) every message no skeleton took,
    keeping ``take`` of each by its index; one that does not decode is marked
    :data:`DAMAGED` in ``grouping.which`` (the reader counts them)."""
    which = grouping.which
    out: dict[int, T] = {}
    for i in np.flatnonzero(which == ALONE).tolist():
        try:
            decoded = message.FromString(messages.payload(i))
        except Exception:  # the runtime's DecodeError: a damaged message
            which[i] = DAMAGED
            continue
        out[i] = take(decoded)
    return out


def fixed64(matrix: NDArray[np.uint8], at: NDArray[np.int64]) -> NDArray[np.uint64]:
    """The little-endian 8-byte numbers at the offsets ``at`` of every row of
    ``matrix``, shape (rows, len(at)); 0 where an offset is -1 (the field is absent,
    protobuf's 0), also in messages too short to hold any number."""
    out = np.zeros((len(matrix), len(at)), dtype="<u8")
    present = np.flatnonzero(at >= 0)
    if len(present):
        cols = np.ascontiguousarray(matrix[:, at[present, None] + np.arange(8)])
        out[:, present] = cols.view("<u8")[..., 0]
    return out


def decode(
    log: Any,
    topic: str,
    messages: Packed,
    message: Any,
    skeleton_of: Callable[[bytes], S | None],
    take: Callable[[Any], T],
) -> tuple[Grouping[S], dict[int, T], NDArray[np.int64]]:
    """:func:`group` and :func:`parse_alone` of a topic's ``messages``: the grouping,
    ``take`` of each message no skeleton took, and the indexes of the messages that
    decode, in log order; the damaged ones are counted in ``log.undecodable``."""
    grouping = group(messages, skeleton_of)
    alone = parse_alone(grouping, messages, message, take)
    damaged = grouping.which == DAMAGED
    bad = int(damaged.sum())
    if bad:
        log.undecodable[topic] = log.undecodable.get(topic, 0) + bad
    return grouping, alone, np.flatnonzero(~damaged)


#: rows compared at a time (bounds the temporaries of a long log's matrix)
_BLOCK = 1 << 15


def _matches(matrix: NDArray[np.uint8], care: NDArray[np.uint8], first: int) -> NDArray[np.bool_]:
    """Per row of ``matrix``: its bits under ``care`` are those of row ``first``."""
    cols = np.flatnonzero(care)
    bits = care[cols]
    want = matrix[first, cols] & bits
    out = np.empty(len(matrix), dtype=bool)
    for lo in range(0, len(matrix), _BLOCK):
        block = matrix[lo : lo + _BLOCK, cols]
        out[lo : lo + _BLOCK] = ((block & bits) == want).all(axis=1)
    return out


#: one field of a message: (number, wire type, start and end of its payload)
Field = tuple[int, int, int, int]


def fields(data: bytes, start: int, end: int) -> list[Field]:
    """The fields of the message in ``data[start:end]``, in order (varint, I64 and
    LEN fields; any other wire type, or a field that runs past ``end``, is
    :class:`Malformed`)."""
    out = []
    i = start
    while i < end:
        key, i = _varint(data, i)
        number, kind = key >> 3, key & 7
        if kind == wire.I64:
            out.append((number, kind, i, i + 8))
            i += 8
        elif kind == wire.LEN:
            size, j = _varint(data, i)
            out.append((number, kind, j, j + size))
            i = j + size
        elif kind == wire.VARINT:
            _, j = _varint(data, i)
            out.append((number, kind, i, j))
            i = j
        else:
            raise Malformed
    if i != end:
        raise Malformed
    return out


def once(found: list[Field], allowed: dict[int, int]) -> dict[int, Field] | None:
    """``found`` by field number if each is in ``allowed`` (number -> wire type) with
    that wire type and at most once (protobuf keeps the last of a scalar written twice:
    no skeleton may guess which), else None."""
    out: dict[int, Field] = {}
    for f in found:
        if allowed.get(f[0]) != f[1] or f[0] in out:
            return None
        out[f[0]] = f
    return out


def _varint(data: bytes, i: int) -> tuple[int, int]:
    value = shift = 0
    while True:
        if i >= len(data):
            raise Malformed
        b = data[i]
        value |= (b & 0x7F) << shift
        i += 1
        if not b & 0x80:
            return value, i
        shift += 7
        if shift > 63:
            raise Malformed
