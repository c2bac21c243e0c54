"""Protobuf wire format, by hand, for the messages the session writes every cycle.

Building protobuf objects costs more than the whole cycle budget of the log; the hot
channels append their fields' bytes directly (a tag, then a varint, a fixed-width
little-endian number, or a length and its bytes). The tests decode what these
functions produce with the protobuf runtime and compare every value.
"""

from __future__ import annotations

import struct

VARINT, I64, LEN, I32 = 0, 1, 2, 5

_DOUBLE = struct.Struct("<d")
_FIXED64 = struct.Struct("<Q")


def tag(number: int, wire_type: int) -> bytes:
    """The key of field ``number`` with ``wire_type``."""
    return varint(number << 3 | wire_type)


def varint(value: int) -> bytes:
    """``value`` (0 ≤ value < 2⁶⁴) as a base-128 varint.

    Up to five bytes (tags, lengths, counters, a timestamp's nanoseconds: < 2³⁵)
    without a loop: this is called on the log's hot path (the nanoseconds' varint of
    every cycle's stamp is four or five bytes, 1.2 µs in the loop)."""
    if 0 <= value < 0x80:
        return _ONE_BYTE[value]
    if 0 < value < 0x4000:
        return bytes((value & 0x7F | 0x80, value >> 7))
    if 0 < value < 1 << 35:
        if value < 1 << 21:
            return bytes((value & 0x7F | 0x80, value >> 7 & 0x7F | 0x80, value >> 14))
        if value < 1 << 28:
            return bytes(
                (
                    value & 0x7F | 0x80,
                    value >> 7 & 0x7F | 0x80,
                    value >> 14 & 0x7F | 0x80,
                    value >> 21,
                )
            )
        return bytes(
            (
                value & 0x7F | 0x80,
                value >> 7 & 0x7F | 0x80,
                value >> 14 & 0x7F | 0x80,
                value >> 21 & 0x7F | 0x80,
                value >> 28,
            )
        )
    if not 0 < value < 1 << 64:
        raise ValueError(f"varint: expected an integer of 0 to 2**64 - 1, got {value}")
    out = bytearray()
    while value >= 0x80:
        out.append(value & 0x7F | 0x80)
        value >>= 7
    out.append(value)
    return bytes(out)


_ONE_BYTE = [bytes((v,)) for v in range(0x80)]


def length_delimited(number: int, payload: bytes) -> bytes:
    """Field ``number`` holding ``payload`` (a string, bytes or a sub-message)."""
    return tag(number, LEN) + varint(len(payload)) + payload


def uint_field(number: int, value: int) -> bytes:
    """A varint field (omitted when 0, as proto3 writes it)."""
    return tag(number, VARINT) + varint(value) if value else b""


def double_field(number: int, value: float) -> bytes:
    """A double field (always written: -0.0 and NaN must survive)."""
    return tag(number, I64) + _DOUBLE.pack(value)


def fixed64_field(number: int, value: int) -> bytes:
    """A fixed64 field (always written)."""
    return tag(number, I64) + _FIXED64.pack(value)


def string_field(number: int, value: str) -> bytes:
    """A string field (omitted when empty)."""
    return length_delimited(number, value.encode()) if value else b""


def packed_doubles(number: int, values: list[float]) -> bytes:
    """A packed repeated double field: the raw little-endian doubles."""
    if not values:
        return b""
    return length_delimited(number, struct.pack(f"<{len(values)}d", *values))


def packed_uints(number: int, values: list[int]) -> bytes:
    """A packed repeated varint field."""
    if not values:
        return b""
    return length_delimited(number, b"".join(varint(v) for v in values))


def timestamp(number: int, t_ns: int) -> bytes:
    """A ``google.protobuf.Timestamp`` field of ``t_ns`` (ns since the epoch).

    The seconds' field (it changes once in a thousand cycles) is kept from the last
    call of the same ``number``, so a cycle's stamp costs one varint, the nanos'."""
    sec, nsec = divmod(t_ns, 1_000_000_000)
    head = _seconds.get(number)
    if head is None or head[0] != sec:
        head = _seconds[number] = (sec, tag(number, LEN), uint_field(1, sec))
    body = head[2] + b"\x10" + varint(nsec) if nsec else head[2]
    return head[1] + _ONE_BYTE[len(body)] + body  # seconds < 2⁶⁴: at most 17 bytes


#: field number -> (seconds, the field's tag, the seconds' field) of the last stamp
_seconds: dict[int, tuple[int, bytes, bytes]] = {}
