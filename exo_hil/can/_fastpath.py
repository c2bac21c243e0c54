"""Precompiled pack/unpack of one DBC message (the codec's fast path).

At load time each message's signals are turned into one straight-line Python function
that packs physical values into an ``int`` (and one that unpacks and range-checks),
with every constant (start bit, mask, scale, offset, range, enum set) taken from the
cantools signal objects. The arithmetic repeats cantools' own conversions
(``round((value - offset) / scale)`` to encode, ``raw * scale + offset`` to decode,
the strict-encode tolerance ``|scale| * 1e-6``), so the result is bit-identical to
cantools -- which the property tests check for every message of both DBCs.

Only little-endian, non-multiplexed messages are supported (the codec checks).
"""

from __future__ import annotations

import math
import struct
from collections.abc import Callable, Mapping
from typing import Any

PackFn = Callable[[Mapping[str, Any]], int]
UnpackFn = Callable[[bytes | bytearray], dict[str, Any]]
RangeFail = Callable[[int, Any], Exception]

_F32 = struct.Struct("<f")
_U32 = struct.Struct("<I")


def _bits_range(sig: Any) -> tuple[int, int]:
    if sig.is_signed:
        return -(1 << (sig.length - 1)), (1 << (sig.length - 1)) - 1
    return 0, (1 << sig.length) - 1


def raw_range(sig: Any) -> tuple[int, int]:
    """Raw integer range allowed by the signal's ``[min|max]`` (and its bit width)."""
    lo, hi = _bits_range(sig)
    scale = float(sig.conversion.scale)
    offset = float(sig.conversion.offset)
    if sig.is_float or scale <= 0:
        return lo, hi
    if sig.minimum is not None:
        lo = max(lo, math.ceil((sig.minimum - offset) / scale - 1e-9))
    if sig.maximum is not None:
        hi = min(hi, math.floor((sig.maximum - offset) / scale + 1e-9))
    return lo, hi


def compile_pack(signals: list[Any], skip: str, fail: RangeFail) -> PackFn:
    """A function ``values -> int`` packing every signal but ``skip`` (the CRC).

    Raises ``fail(index, value)`` for a value outside ``[min - tol, max + tol]`` (as
    cantools strict encode), NaN/inf, or a raw value that does not fit its bits.
    """
    ns: dict[str, Any] = {"_fail": fail, "_f32": _F32.pack, "_u32": _U32.unpack, "round": round}
    lines = ["def pack(values):"]
    terms = []
    for i, sig in enumerate(signals):
        if sig.name == skip:
            continue
        conv = sig.conversion
        tol = abs(conv.scale) * 1e-6
        lo = -math.inf if sig.minimum is None else sig.minimum - tol
        hi = math.inf if sig.maximum is None else sig.maximum + tol
        ns[f"LO{i}"], ns[f"HI{i}"] = lo, hi
        ns[f"SC{i}"], ns[f"OF{i}"] = conv.scale, conv.offset
        v, r = f"v{i}", f"r{i}"
        lines.append(f"    {v} = values[{sig.name!r}]")
        if sig.is_float:
            lines.append(f"    if not (LO{i} <= {v} <= HI{i}): raise _fail({i}, {v})")
            lines.append(f"    {r} = _u32(_f32({v}))[0]")
        else:
            lines.append(f"    if {v} != {v} or {v} in (_inf, _ninf): raise _fail({i}, {v})")
            if conv.scale == 1 and conv.offset == 0:
                lines.append(f"    {r} = round({v})")
            else:
                lines.append(f"    {r} = round(({v} - OF{i}) / SC{i})")
            if sig.choices:
                ns[f"CH{i}"] = frozenset(int(k) for k in sig.choices)
                lines.append(
                    f"    if {r} not in CH{i} and not (LO{i} <= {v} <= HI{i}): "
                    f"raise _fail({i}, {v})"
                )
            else:
                lines.append(f"    if not (LO{i} <= {v} <= HI{i}): raise _fail({i}, {v})")
            blo, bhi = _bits_range(sig)
            ns[f"BL{i}"], ns[f"BH{i}"] = blo, bhi
            lines.append(f"    if not (BL{i} <= {r} <= BH{i}): raise _fail({i}, {v})")
            if sig.is_signed:
                lines.append(f"    {r} &= {(1 << sig.length) - 1}")
        terms.append(f"({r} << {sig.start})" if sig.start else r)
    lines.append("    return " + (" | ".join(terms) if terms else "0"))
    ns["_inf"], ns["_ninf"] = math.inf, -math.inf
    exec(compile("\n".join(lines), f"<pack {signals[0].name}>", "exec"), ns)
    fn: PackFn = ns["pack"]
    return fn


def compile_unpack(signals: list[Any], bad_range: RangeFail, bad_choice: RangeFail) -> UnpackFn:
    """A function ``data -> {name: physical value}`` that range- and enum-checks.

    Values are ``raw * scale + offset`` exactly as cantools computes them (ints stay
    ints for integer conversions); float32 signals must lie in ``[min, max]`` (NaN
    fails). ``bad_range(index, value)`` / ``bad_choice(index, raw)`` build the errors.
    """
    ns: dict[str, Any] = {
        "_br": bad_range,
        "_bc": bad_choice,
        "_f32": _F32.unpack,
        "_u32": _U32.pack,
    }
    lines = ["def unpack(data):", "    x = int.from_bytes(data, 'little')"]
    items = []
    for i, sig in enumerate(signals):
        conv = sig.conversion
        r = f"r{i}"
        mask = (1 << sig.length) - 1
        lines.append(
            f"    {r} = (x >> {sig.start}) & {mask}" if sig.start else f"    {r} = x & {mask}"
        )
        if sig.is_float:
            lines.append(f"    {r} = _f32(_u32({r}))[0]")
            lo = -math.inf if sig.minimum is None else sig.minimum
            hi = math.inf if sig.maximum is None else sig.maximum
            ns[f"LO{i}"], ns[f"HI{i}"] = lo, hi
            lines.append(f"    if not (LO{i} <= {r} <= HI{i}): raise _br({i}, {r})")
            items.append(f"{sig.name!r}: {r}")
            continue
        if sig.is_signed:
            lines.append(f"    if {r} >> {sig.length - 1}: {r} -= {1 << sig.length}")
        if sig.choices:
            ns[f"CH{i}"] = frozenset(int(k) for k in sig.choices)
            lines.append(f"    if {r} not in CH{i}: raise _bc({i}, {r})")
        else:
            rlo, rhi = raw_range(sig)
            blo, bhi = _bits_range(sig)
            if rlo > blo or rhi < bhi:
                lines.append(f"    if not ({rlo} <= {r} <= {rhi}): raise _br({i}, {r})")
        ns[f"SC{i}"], ns[f"OF{i}"] = conv.scale, conv.offset
        items.append(f"{sig.name!r}: {r} * SC{i} + OF{i}")
    lines.append("    return {" + ", ".join(items) + "}")
    exec(compile("\n".join(lines), f"<unpack {signals[0].name}>", "exec"), ns)
    fn: UnpackFn = ns["unpack"]
    return fn
