"""End-to-end protection (AUTOSAR E2E style): CRCs and an alive-counter monitor.

Every exo-hil message starts with a CRC and an alive counter (see the DBC):

- CAN FD (``exo.dbc``): ``CRC`` is CRC-16/CCITT-FALSE (poly 0x1021, init 0xFFFF, not
  reflected, xorout 0; check value of ``b"123456789"`` = 0x29B1) stored little-endian
  in bytes 0..1; ``Counter`` is 8 bits (byte 2), so the counter modulus is 256.
- Classic CAN (``exo_classic.dbc``): ``CRC`` is CRC-8 SAE J1850 (poly 0x1D, init 0xFF,
  xorout 0xFF; check 0x4B) in byte 0; ``Counter`` is 4 bits (low nibble of byte 1),
  modulus 16.

The CRC is computed over the message's 16-bit *data id* (DBC attribute ``E2EDataID``,
equal to the frame id) as two big-endian bytes, followed by every payload byte after
the CRC field (counter, signals and reserved bits). The data id is never transmitted,
so a frame that arrives under another id (or meant for another receiver) fails the
check even when its bytes are intact.
"""

from __future__ import annotations

import binascii
import functools
from collections.abc import Callable, Sequence

from exo_hil.can.errors import RepeatedCounterError, StaleCounterError


@functools.cache
def _table16(poly: int) -> tuple[int, ...]:
    table = []
    for byte in range(256):
        crc = byte << 8
        for _ in range(8):
            crc = ((crc << 1) ^ poly) if crc & 0x8000 else (crc << 1)
        table.append(crc & 0xFFFF)
    return tuple(table)


@functools.cache
def _table8(poly: int) -> tuple[int, ...]:
    table = []
    for byte in range(256):
        crc = byte
        for _ in range(8):
            crc = ((crc << 1) ^ poly) if crc & 0x80 else (crc << 1)
        table.append(crc & 0xFF)
    return tuple(table)


def crc16_ccitt_false(data: bytes | bytearray | memoryview, crc: int = 0xFFFF) -> int:
    """CRC-16/CCITT-FALSE of ``data`` (poly 0x1021, init 0xFFFF, no reflection, xorout 0)."""
    t = _table16(0x1021)
    for b in data:
        crc = ((crc << 8) & 0xFFFF) ^ t[(crc >> 8) ^ b]
    return crc


def crc8_sae_j1850(data: bytes | bytearray | memoryview, crc: int = 0xFF) -> int:
    """CRC-8 SAE J1850 of ``data`` (poly 0x1D, init 0xFF, no reflection, xorout 0xFF)."""
    t = _table8(0x1D)
    for b in data:
        crc = t[crc ^ b]
    return crc ^ 0xFF


def e2e_crc(data_id: int, payload: bytes | bytearray | memoryview, *, fd: bool) -> int:
    """The E2E CRC of a frame: over ``data_id`` (2 bytes, big-endian) then ``payload``.

    ``payload`` is the frame data *without* the CRC field (FD: bytes 2.., classic: 1..).
    """
    head = bytes(((data_id >> 8) & 0xFF, data_id & 0xFF))
    if fd:
        # binascii.crc_hqx is the same non-reflected 0x1021 CRC, in C.
        return binascii.crc_hqx(payload, binascii.crc_hqx(head, 0xFFFF))
    # CRC-8 J1850 chains through the un-inverted register.
    return crc8_sae_j1850(payload, crc8_sae_j1850(head) ^ 0xFF)


def e2e_crc_init(data_id: int, *, fd: bool) -> int:
    """The CRC register after the data id: the start value for the payload bytes.

    FD: the CRC-16 register (continue with ``binascii.crc_hqx(payload, init)``);
    classic: the *un-inverted* CRC-8 register (continue with the table of
    :func:`crc8_table`, then xor 0xFF).
    """
    head = bytes(((data_id >> 8) & 0xFF, data_id & 0xFF))
    return binascii.crc_hqx(head, 0xFFFF) if fd else crc8_sae_j1850(head) ^ 0xFF


def crc8_table() -> tuple[int, ...]:
    """The 256-entry table of CRC-8 SAE J1850 (poly 0x1D): ``crc = table[crc ^ byte]``."""
    return _table8(0x1D)


def crc16_table() -> tuple[int, ...]:
    """The 256-entry table of CRC-16/CCITT-FALSE (poly 0x1021):
    ``crc = (crc << 8) & 0xFFFF ^ table[(crc >> 8) ^ byte]``."""
    return _table16(0x1021)


def e2e_crc_function(data_id: int, *, fd: bool) -> Callable[[bytes | bytearray], int]:
    """``payload -> e2e_crc(data_id, payload, fd=fd)`` with the data id folded in once."""
    head = bytes(((data_id >> 8) & 0xFF, data_id & 0xFF))
    if fd:
        init16 = binascii.crc_hqx(head, 0xFFFF)
        hqx = binascii.crc_hqx

        def crc16(payload: bytes | bytearray) -> int:
            return hqx(payload, init16)

        return crc16
    init8 = crc8_sae_j1850(head) ^ 0xFF
    table = _table8(0x1D)

    def crc8(payload: bytes | bytearray) -> int:
        crc = init8
        for b in payload:
            crc = table[crc ^ b]
        return crc ^ 0xFF

    return crc8


class CounterMonitor:
    """Stateful alive-counter check, one sequence per frame id.

    A frame is accepted when its counter advances the last accepted one by 1 to
    ``window`` steps (mod ``modulus``): up to ``window - 1`` lost frames are
    tolerated. A delta of 0 raises :class:`RepeatedCounterError`; any other delta
    (an old, reordered or far-jumped frame) raises :class:`StaleCounterError`.
    Rejected frames do not move the reference, except for resynchronisation: after
    a stale frame, a frame whose counter is exactly that stale frame's + 1 is
    accepted and becomes the new reference (two consecutive frames agreeing on a
    new sequence, e.g. after the sender restarted or after a long gap). The first
    frame of an id, and the first after :meth:`reset`, is always accepted.

    Parameters
    ----------
    modulus
        Counter modulus (``Codec.counter_modulus``: 256 on FD, 16 on classic).
    window
        Largest accepted advance; default ``modulus // 4`` (FD 64, classic 4).
        Must satisfy ``1 <= window < modulus // 2`` so that old frames are rejected.
    """

    __slots__ = ("_candidate", "_last", "modulus", "window")

    def __init__(self, modulus: int, window: int | None = None) -> None:
        if modulus < 4:
            raise ValueError(f"counter modulus must be >= 4, got {modulus}")
        w = modulus // 4 if window is None else window
        if not 1 <= w < modulus // 2:
            raise ValueError(f"counter window must be in [1, {modulus // 2 - 1}], got {w}")
        self.modulus = modulus
        self.window = w
        self._last: dict[int, int] = {}
        self._candidate: dict[int, int] = {}

    def check(self, frame_id: int, counter: int, name: str = "") -> int:
        """Accept ``counter`` for ``frame_id`` or raise; returns frames lost (delta - 1)."""
        last = self._last.get(frame_id)
        if last is None:
            self._last[frame_id] = counter
            return 0
        delta = (counter - last) % self.modulus
        if 1 <= delta <= self.window:
            self._last[frame_id] = counter
            self._candidate.pop(frame_id, None)
            return delta - 1
        label = name or f"0x{frame_id:03X}"
        if delta == 0:
            raise RepeatedCounterError(
                f"Repeated E2E counter in message {label}: expected {(last + 1) % self.modulus}"
                f" (up to {self.window} ahead), got {counter} again."
            )
        cand = self._candidate.get(frame_id)
        if cand is not None and (counter - cand) % self.modulus == 1:
            self._last[frame_id] = counter
            del self._candidate[frame_id]
            return 0
        self._candidate[frame_id] = counter
        raise StaleCounterError(
            f"Stale E2E counter in message {label}: expected {(last + 1) % self.modulus}.."
            f"{(last + self.window) % self.modulus} (mod {self.modulus}), got {counter}."
        )

    def reset(self, frame_ids: Sequence[int] | None = None) -> None:
        """Forget the history of ``frame_ids`` (all ids when None)."""
        if frame_ids is None:
            self._last.clear()
            self._candidate.clear()
            return
        for fid in frame_ids:
            self._last.pop(fid, None)
            self._candidate.pop(fid, None)
