"""Frames that must be rejected: pure functions over ``can.Message`` (no I/O).

Each takes a valid frame built by the shared codec and breaks exactly one E2E or
format property, keeping the others intact (a frame with a wrong DLC carries a CRC
that is correct for its shortened payload, an out-of-range value is re-sealed, …),
so the receiver's rejection can only come from the check under test.
"""

from __future__ import annotations

import can

from exo_hil.can.codec import Codec
from exo_hil.can.e2e import e2e_crc
from exo_hil.can.lint import FD_PAYLOAD_SIZES

__all__ = [
    "FD_SIZES",
    "flip_crc",
    "patch_signal",
    "reseal",
    "resize",
    "retarget",
    "unused_ids",
]

#: Valid CAN FD payload sizes.
FD_SIZES = tuple(sorted(FD_PAYLOAD_SIZES))  #: the CAN FD payload lengths, ascending


def _crc_bytes(codec: Codec) -> int:
    return 2 if codec.is_fd else 1


def _copy(frame: can.Message, *, arbitration_id: int | None = None, data: bytes) -> can.Message:
    return can.Message(
        arbitration_id=frame.arbitration_id if arbitration_id is None else arbitration_id,
        is_extended_id=False,
        data=data,
        is_fd=frame.is_fd,
        bitrate_switch=frame.bitrate_switch,
    )


def reseal(codec: Codec, frame: can.Message, data_id: int | None = None) -> can.Message:
    """``frame`` with its E2E CRC recomputed over ``data_id`` (default: its own id)."""
    k = _crc_bytes(codec)
    data = bytes(frame.data)
    did = frame.arbitration_id if data_id is None else data_id
    crc = e2e_crc(did, data[k:], fd=codec.is_fd)
    return _copy(frame, data=crc.to_bytes(k, "little") + data[k:])


def flip_crc(codec: Codec, frame: can.Message) -> can.Message:
    """``frame`` with one bit of its CRC field inverted (payload intact)."""
    data = bytearray(frame.data)
    data[0] ^= 0x01
    return _copy(frame, data=bytes(data))


def retarget(codec: Codec, frame: can.Message, new_id: int) -> can.Message:
    """``frame``'s bytes, CRC untouched, sent under ``new_id`` (a replay to another node)."""
    return _copy(frame, arbitration_id=new_id, data=bytes(frame.data))


def resize(codec: Codec, frame: can.Message, *, longer: bool) -> can.Message:
    """``frame`` one valid size shorter or longer, re-sealed over the new payload."""
    n = len(frame.data)
    if codec.is_fd:
        if longer:
            size = next(s for s in FD_SIZES if s > n) if n < 64 else 48
        else:
            size = max(s for s in FD_SIZES if s < n)
    else:
        size = min(n + 1, 8) if longer and n < 8 else n - 1
    data = bytes(frame.data)[:size].ljust(size, b"\x00")
    return reseal(codec, _copy(frame, data=data))


def patch_signal(codec: Codec, frame: can.Message, signal: str, raw: int) -> can.Message:
    """``frame`` with the raw bits of ``signal`` set to ``raw`` (two's complement), re-sealed."""
    msg = codec.database.get_message_by_frame_id(frame.arbitration_id)
    sig = msg.get_signal_by_name(signal)
    length = int(sig.length)
    start = int(sig.start)
    mask = (1 << length) - 1
    acc = int.from_bytes(bytes(frame.data), "little")
    acc = (acc & ~(mask << start)) | ((raw & mask) << start)
    data = acc.to_bytes(len(frame.data), "little")
    return reseal(codec, _copy(frame, data=data))


def unused_ids(codec: Codec, count: int = 2) -> list[int]:
    """``count`` 11-bit ids that are no message of the DBC (from the top of the range)."""
    known = {m.frame_id for m in codec.database.messages}
    out: list[int] = []
    for fid in (0x050, 0x7F0, 0x3FF, 0x7EF, 0x051):
        if fid not in known:
            out.append(fid)
        if len(out) == count:
            break
    return out
