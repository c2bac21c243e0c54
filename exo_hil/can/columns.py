"""Decoding many frames of one message at once, column by column, with numpy.

A session log holds about 100 000 frames per 20 s; decoding them one by one through
:meth:`Codec.decode <exo_hil.can.codec.Codec.decode>` costs about 10 µs each on the
development machine, the largest part of analysing a log. A :class:`ColumnDecoder`
takes every payload of one frame id at once as a byte matrix and runs the *same*
checks as the per-frame decoder, each as one array operation over all rows:

1. the frame format (CAN FD or classic) and the payload length;
2. the E2E CRC (the table-driven CRC-16/CCITT-FALSE or CRC-8 SAE J1850 of
   :mod:`exo_hil.can.e2e`, over the data id and the bytes after the CRC field);
3. every signal in range: enum signals hold a ``VAL_`` value, integer signals lie in
   their ``[min|max]`` (compared as raw integers), float signals lie in theirs (NaN
   fails).

A row decodes when it passes all of them, exactly when ``Codec.decode`` of that
frame does not raise (the property tests hold the two equal on random and corrupted
frames). The decoded rows' physical values come back per signal as float64 arrays,
computed as the per-frame path computes them (``raw * scale + offset``).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from exo_hil.can.e2e import crc8_table, crc16_table, e2e_crc_init
from exo_hil.can.spec import MessageSpec, SignalSpec

BoolArray = NDArray[np.bool_]
FloatArray = NDArray[np.float64]

_CRC8 = np.array(crc8_table(), dtype=np.uint8)
_CRC16 = np.array(crc16_table(), dtype=np.uint16)


@dataclass(frozen=True)
class Columns:
    """The result of decoding a batch of payloads of one frame id."""

    ok: BoolArray  #: per input row: the frame decodes
    values: dict[str, FloatArray]  #: per signal (not the CRC): physical values of the ok rows

    @property
    def count(self) -> int:
        """Rows that decoded."""
        return int(np.count_nonzero(self.ok))


class ColumnDecoder:
    """Vectorised twin of the per-frame decoder of one DBC message (see the module);
    ``spec`` is the codec's compiled message, kept for the caller."""

    def __init__(self, spec: MessageSpec) -> None:
        self.spec = spec
        self._first = spec.crc_bytes
        # the MAC and the session nonces (opaque in the table) are 64-bit keys, not
        # physical values: checked by exo_hil.can.secoc, not decoded in batches
        self._signals = [s for s in spec.sigs if s.start >= 8 * spec.crc_bytes and not s.opaque]
        mask = spec.reserved_mask.to_bytes(spec.length, "little")
        self._reserved = np.frombuffer(mask, dtype=np.uint8) if any(mask) else None
        for sig in self._signals:
            lo, hi = sig.start // 8, (sig.start + sig.length - 1) // 8
            if hi - lo + 1 > 8 or (sig.length == 64 and not sig.is_float):
                raise ValueError(
                    f"signal {sig.name} of {spec.name}: expected at most 8 bytes wide and, "
                    f"if an integer, narrower than 64 bits"
                )
        self._crc_init = e2e_crc_init(spec.data_id, fd=spec.crc_bytes == 2)

    def decode(self, payloads: Sequence[bytes], fd: Sequence[bool] | BoolArray) -> Columns:
        """Decode ``payloads`` (one per frame, all of this id) sent with the FD flags ``fd``."""
        spec = self.spec
        rows = len(payloads)
        lengths = np.fromiter(map(len, payloads), dtype=np.intp, count=rows)
        ok = (lengths == spec.length) & (np.asarray(fd, dtype=bool) == spec.is_fd)
        if rows == 0 or not ok.any():
            return Columns(ok, {s.name: np.zeros(0) for s in self._signals})
        sel = np.flatnonzero(ok)
        data = np.frombuffer(b"".join([payloads[i] for i in sel.tolist()]), dtype=np.uint8)
        return self._decode(ok, sel, data.reshape(len(sel), spec.length))

    def decode_padded(
        self, padded: NDArray[np.uint8], lengths: NDArray[np.int64], fd: BoolArray
    ) -> Columns:
        """:meth:`decode` of payloads given as the rows of ``padded`` (each zero-padded
        beyond its length in ``lengths``), as :func:`exo_hil.log.can.columns` holds them."""
        spec = self.spec
        ok = (lengths == spec.length) & (np.asarray(fd, dtype=bool) == spec.is_fd)
        if len(lengths) == 0 or not ok.any():
            return Columns(ok, {s.name: np.zeros(0) for s in self._signals})
        sel = np.flatnonzero(ok)
        return self._decode(ok, sel, np.ascontiguousarray(padded[sel, : spec.length]))

    def _decode(self, ok: BoolArray, sel: NDArray[np.intp], data: NDArray[np.uint8]) -> Columns:
        """The checks and values of the rows ``sel`` of ``ok``, their payloads ``data``."""
        good = self._crc_ok(data)
        if self._reserved is not None:  # reserved bits fail closed, as in the codec
            good &= ~np.any(data & self._reserved, axis=1)
        raws = []
        for sig in self._signals:
            raw = _extract(data, sig)
            good &= _in_range(raw, sig)
            raws.append(raw)
        ok[sel] = good
        values = {s.name: _physical(r[good], s) for s, r in zip(self._signals, raws, strict=True)}
        return Columns(ok, values)

    def _crc_ok(self, data: NDArray[np.uint8]) -> BoolArray:
        rows, length = data.shape
        if self._first == 2:  # CRC-16/CCITT-FALSE, big-endian register, stored little-endian
            crc = np.full(rows, self._crc_init, dtype=np.uint16)
            for j in range(2, length):
                crc = (crc << 8) ^ _CRC16[(crc >> 8) ^ data[:, j]]
            stored = data[:, 0].astype(np.uint16) | (data[:, 1].astype(np.uint16) << 8)
            return np.asarray(crc == stored)
        crc8 = np.full(rows, self._crc_init, dtype=np.uint8)
        for j in range(1, length):
            crc8 = _CRC8[crc8 ^ data[:, j]]
        return np.asarray((crc8 ^ 0xFF) == data[:, 0])


def _extract(data: NDArray[np.uint8], sig: SignalSpec) -> NDArray[np.int64] | FloatArray:
    """The raw value of ``sig`` in every row: int64 (sign-extended when signed), or the
    float itself for float signals."""
    lo, hi = sig.start // 8, (sig.start + sig.length - 1) // 8
    acc = np.zeros(len(data), dtype=np.uint64)
    for j in range(hi - lo + 1):
        acc |= data[:, lo + j].astype(np.uint64) << np.uint64(8 * j)
    acc = (acc >> np.uint64(sig.start - 8 * lo)) & np.uint64(sig.mask)
    if sig.is_float:
        if sig.length == 32:
            with np.errstate(invalid="ignore"):  # signalling NaN bit patterns are data here
                return acc.astype(np.uint32).view(np.float32).astype(np.float64)
        return acc.view(np.float64).copy()
    if sig.signed:
        out = acc.view(np.int64).copy()
        neg = (acc >> np.uint64(sig.length - 1)) != 0
        out[neg] -= np.int64(1) << np.int64(sig.length)
        return out
    return acc.view(np.int64).copy()


def _in_range(raw: NDArray[np.int64] | FloatArray, sig: SignalSpec) -> BoolArray:
    if sig.is_float:
        lo = -np.inf if sig.minimum is None else sig.minimum
        hi = np.inf if sig.maximum is None else sig.maximum
        return np.asarray((raw >= lo) & (raw <= hi))  # NaN compares false: fails
    if sig.choices is not None:
        return np.isin(raw, np.array(sorted(sig.choices), dtype=np.int64))
    return np.asarray((raw >= sig.raw_lo) & (raw <= sig.raw_hi))


def _physical(raw: NDArray[np.int64] | FloatArray, sig: SignalSpec) -> FloatArray:
    if sig.is_float:
        return raw.astype(np.float64)
    if sig.scale == 1.0 and sig.offset == 0.0:
        return raw.astype(np.float64)
    return raw.astype(np.float64) * sig.scale + sig.offset
