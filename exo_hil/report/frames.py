"""The ``/can`` frames of a session log: read, decode, and reduce to the limits audit.

- :func:`log_frames` / :func:`valid_frames`: every record as a python-can message
  (the reference of what ``exo-hil export`` writes, a block at a time, with
  :func:`valid_frame_blocks`);
- :func:`frame_audit`: the torques the audit needs, decoded per frame id in one batch
  (:mod:`exo_hil.can.columns`), about ten times faster on a 20 s log. With
  ``batch=False`` (and for a drive profile's codec, which has no batch decoder) it
  decodes the frames one by one with :meth:`Codec.decode
  <exo_hil.can.codec.Codec.decode>` instead, a block at a time; the tests hold the
  two equal, on real logs and on corrupted ones.
"""

from __future__ import annotations

import contextlib
from array import array
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import can
import numpy as np
from numpy.typing import NDArray

from exo_hil.can.codec import Codec
from exo_hil.can.lint import FD_PAYLOAD_SIZES
from exo_hil.can.messages import DriveStatus, Message, TorqueCommand
from exo_hil.errors import FrameError
from exo_hil.log import can as can_channel
from exo_hil.log.file import SessionLog

FloatArray = NDArray[np.float64]

#: (time ns, id, extended, fd, brs, error, rx, payload) of one ``/can`` frame
CanFields = can_channel.CanFields


def frame_problem(fields: CanFields) -> str | None:
    """Why a ``/can`` record is not a CAN frame at all, or None when it is one: an id
    outside 11 bits (29 when extended), or a payload length no frame can have (more
    than 8 bytes classic; for CAN FD one of 0-8, 12, 16, 20, 24, 32, 48, 64 bytes).
    ``exo-hil export`` skips such records and the limits audit counts them as
    undecodable (:attr:`FrameAudit.invalid`), so both see the same frames."""
    _, ident, ext, fd, _, _, _, payload = fields
    bits = 29 if ext else 11
    if not 0 <= ident < 1 << bits:
        return f"id {ident} is not a {bits}-bit CAN id"
    n = len(payload)
    if fd and n not in FD_PAYLOAD_SIZES:
        return f"a CAN FD payload of {n} bytes (expected 0-8, 12, 16, 20, 24, 32, 48 or 64)"
    if not fd and n > 8:
        return f"a classic CAN payload of {n} bytes (expected at most 8)"
    return None


def valid_mask(frames: can_channel.CanColumns) -> NDArray[np.bool_]:
    """Per frame of ``frames``: it is a CAN frame (:func:`frame_problem` finds nothing),
    in one pass over the columns."""
    ids, lengths = frames.ident, frames.length
    return (
        (ids >= 0)
        & (ids < np.where(frames.extended, 1 << 29, 1 << 11))
        & np.where(frames.fd, np.isin(lengths, sorted(FD_PAYLOAD_SIZES)), lengths <= 8)
    )


#: frames made python-can messages at a time (the frame-by-frame audit, the export)
_BLOCK = 1 << 14


def valid_frame_blocks(
    frames: can_channel.CanColumns, block: int = _BLOCK
) -> Iterator[list[can.Message]]:
    """The frames of ``frames`` that are CAN frames (:func:`valid_mask`), in log order,
    as python-can messages, ``block`` at a time (what ``exo-hil export`` writes: a
    long log's frames are never all python-can objects at once)."""
    rows = np.flatnonzero(valid_mask(frames))
    for lo in range(0, len(rows), block):
        yield [_message(f, f[7]) for f in can_channel.fields_of(frames, rows[lo : lo + block])]


def can_fields(log: SessionLog) -> list[CanFields]:
    """The fields of every ``/can`` frame (:func:`exo_hil.log.can.read`)."""
    return can_channel.read(log)


def _message(fields: CanFields, data: bytes) -> can.Message:
    t_ns, ident, ext, fd, brs, err, rx, _ = fields
    return can.Message(
        timestamp=t_ns * 1e-9,
        arbitration_id=ident,
        is_extended_id=ext,
        is_fd=fd,
        bitrate_switch=brs,
        is_error_frame=err,
        data=data,
        is_rx=rx,
    )


def log_frames(log: SessionLog) -> list[tuple[str, can.Message]]:
    """``(direction, frame)`` of every ``/can`` record, as python-can messages (also
    those :func:`frame_problem` finds are not CAN frames: see :func:`valid_frames`)."""
    cached = log.cache.get("frames")
    if cached is not None:
        return cached  # type: ignore[no-any-return]
    out = [("rx" if f[6] else "tx", _message(f, f[7])) for f in can_fields(log)]
    log.cache["frames"] = out
    return out


def valid_frames(log: SessionLog) -> tuple[list[tuple[str, can.Message]], int]:
    """``(direction, frame)`` of every ``/can`` record that is a CAN frame, and the
    number of records skipped: malformed ones (``log.undecodable``) and those that
    :func:`frame_problem` refuses."""
    fields = can_fields(log)
    frames = log_frames(log)
    out = [fr for f, fr in zip(fields, frames, strict=True) if frame_problem(f) is None]
    return out, len(frames) - len(out) + log.undecodable.get("/can", 0)


@dataclass
class FrameAudit:
    """What the limits audits read from the frames, per configured node (in log order)."""

    frames: int  #: ``/can`` records
    undecodable: int  #: frames that fail any check of the codec (or are ``invalid``)
    commands: int  #: decoded TorqueCommand frames sent by the master (``tx``)
    statuses: int  #: decoded DriveStatus frames of the configured nodes (``rx``)
    commanded: list[FloatArray]  #: torque of every command slot of the node
    control: list[NDArray[np.int64]]  #: the slot's control word (a ControlWord value)
    applied: list[FloatArray]  #: torque the node's statuses report
    applied_t_ns: list[NDArray[np.int64]]  #: log time of each of those statuses
    #: records that are not CAN frames (:func:`frame_problem`), among ``undecodable``
    invalid: int = 0
    #: position, velocity and state (a DriveState value) those statuses report
    position: list[FloatArray] = field(default_factory=list)
    velocity: list[FloatArray] = field(default_factory=list)
    state: list[NDArray[np.int64]] = field(default_factory=list)


def frame_audit(
    log: SessionLog, codec: Codec, nodes: list[int], *, batch: bool = True, release: bool = False
) -> FrameAudit:
    """:class:`FrameAudit` of ``log`` for ``nodes`` (cached per log). ``release``: let
    go of the ``/can`` columns (:func:`~exo_hil.log.can.release`) as soon as the
    frames are decoded, before the audit's values are joined."""
    key = audit_key(nodes, batch=batch)
    cached = log.cache.get(key)
    if cached is not None:
        return cached  # type: ignore[no-any-return]
    if batch:
        audit = _batch_audit(log, codec, nodes, release=release)
    else:
        audit = _frame_by_frame_audit(log, codec, nodes)
    if release:
        can_channel.release(log)
    log.cache[key] = audit
    return audit


def _frame_by_frame_audit(log: SessionLog, codec: Codec, nodes: list[int]) -> FrameAudit:
    """:class:`FrameAudit` with ``codec.decode`` of each frame as a python-can message,
    a block of frames at a time (a drive profile's codec, the reference of the batch
    audit): the frames are never all python-can objects at once, nor the values Python
    floats."""
    index = {node: i for i, node in enumerate(nodes)}
    commanded, applied, position, velocity = ([array("d") for _ in nodes] for _ in range(4))
    control, applied_t, state = ([array("q") for _ in nodes] for _ in range(3))
    frames = can_channel.columns(log)
    invalid = undecodable = n_cmd = n_status = 0
    decode = codec.decode
    for lo in range(0, frames.count, _BLOCK):
        for fields in can_channel.fields_of(frames, np.arange(lo, min(lo + _BLOCK, frames.count))):
            msg: Message | None = None
            if frame_problem(fields) is not None:
                invalid += 1
            else:
                with contextlib.suppress(FrameError):  # msg stays None: undecodable
                    msg = decode(_message(fields, fields[7]))
            rx = fields[6]
            if msg is None:
                undecodable += 1
            elif not rx and isinstance(msg, TorqueCommand):
                n_cmd += 1
                for sp in msg.setpoints:
                    if sp.node in index:
                        commanded[index[sp.node]].append(sp.torque_nm)
                        control[index[sp.node]].append(int(sp.control))
            elif rx and isinstance(msg, DriveStatus) and msg.node in index:
                n_status += 1
                i = index[msg.node]
                applied[i].append(msg.torque_nm)
                t_ns = fields[0]  # as the columns hold it: a time past 2**63 - 1 ns wraps
                applied_t[i].append(t_ns - (1 << 64) if t_ns >> 63 else t_ns)
                position[i].append(msg.position_rad)
                velocity[i].append(msg.velocity_rad_s)
                state[i].append(int(msg.state))

    def floats(values: list[array[float]]) -> list[FloatArray]:
        return [np.frombuffer(v, dtype=np.float64).copy() for v in values]

    def ints(values: list[array[int]]) -> list[NDArray[np.int64]]:
        return [np.frombuffer(v, dtype=np.int64).copy() for v in values]

    return FrameAudit(
        frames=frames.count,
        undecodable=undecodable,
        commands=n_cmd,
        statuses=n_status,
        commanded=floats(commanded),
        control=ints(control),
        applied=floats(applied),
        applied_t_ns=ints(applied_t),
        invalid=invalid,
        position=floats(position),
        velocity=floats(velocity),
        state=ints(state),
    )


_GONE = np.zeros(0)  # a joined piece's place


class _Parts:
    """Per-node pieces (row numbers and values) gathered id by id, joined in log order."""

    def __init__(self, n: int) -> None:
        self.rows: list[list[NDArray[np.intp]]] = [[] for _ in range(n)]
        self.values: list[list[list[NDArray[Any]]]] = [[] for _ in range(n)]

    def add(self, i: int, rows: NDArray[np.intp], *values: NDArray[Any]) -> None:
        self.rows[i].append(rows)
        self.values[i].append(list(values))

    def take(self, i: int, dtypes: Sequence[type]) -> list[NDArray[Any]]:
        """Node ``i``'s values in log order, one array per ``dtypes`` entry; each piece
        is let go once joined (a long log's audit then holds its values about once)."""
        rows, values = self.rows[i], self.values[i]
        self.rows[i], self.values[i] = [], []
        if not rows:
            return [np.zeros(0, dtype=d) for d in dtypes]
        order = np.argsort(np.concatenate(rows), kind="stable")
        out = []
        for k, dtype in enumerate(dtypes):
            joined: NDArray[Any] = np.concatenate([v[k] for v in values]).astype(dtype, copy=False)
            for v in values:
                v[k] = _GONE
            out.append(joined[order])
        return out


class BatchDecode:
    """The batch audit's decoding, one block of ``/can`` columns at a time: the whole
    log's at once, or a log's batches in order as it is read
    (:class:`~exo_hil.report.analysis.AuditReader`). Each node's values keep their
    row numbers in the log, so the audit is the same however the log was cut into
    blocks."""

    def __init__(
        self, codec: Codec, nodes: list[int], decoders: Mapping[int, Any] | None = None
    ) -> None:
        self.codec = codec
        self.index = {node: i for i, node in enumerate(nodes)}
        self.cmd, self.status = _Parts(len(nodes)), _Parts(len(nodes))
        #: frame id -> its batch decoder (None: not the DBC's), built as ids show up
        #: unless given
        self.decoders: dict[int, Any] = dict(decoders or {})
        self.total = self.decoded = self.invalid = self.n_cmd = self.n_status = 0

    def add(self, frames: can_channel.CanColumns) -> bool:
        """Decode ``frames``, the log's next rows; False (nothing of them added): a
        frame id whose layout the batch decoder does not take (decode frame by frame)."""
        ids, lengths, is_fd, is_rx = frames.ident, frames.length, frames.fd, frames.rx
        # records that are not CAN frames (frame_problem, vectorised) never decode, nor
        # do error and extended-id frames (an exo-hil DBC has 11-bit ids only)
        valid = valid_mask(frames)
        plain = valid & ~(frames.extended | frames.error)
        present = np.unique(ids[plain]).tolist()
        for fid in present:
            if fid not in self.decoders:
                try:
                    self.decoders[fid] = self.codec.column_decoder(fid)
                except FrameError:  # an id the DBC does not define: none of it decodes
                    self.decoders[fid] = None
                except ValueError:  # a layout the batch decoder does not take
                    return False
        first = self.total
        for fid in present:
            decoder = self.decoders[fid]
            if decoder is None:
                continue
            rows = np.flatnonzero((ids == fid) & plain)
            cols = decoder.decode_padded(frames.payload[rows], lengths[rows], is_fd[rows])
            self.decoded += cols.count
            ok_rows = rows[cols.ok]
            spec, values = decoder.spec, cols.values
            if spec.kind == "TorqueCommand":
                tx = ~is_rx[ok_rows]
                self.n_cmd += int(np.count_nonzero(tx))
                at = ok_rows[tx] + first
                for node, tkey, ckey in spec.slot_keys:
                    if node in self.index:
                        self.cmd.add(self.index[node], at, values[tkey][tx], values[ckey][tx])
            elif spec.kind == "DriveStatus" and spec.node in self.index:
                got = is_rx[ok_rows]
                self.n_status += int(np.count_nonzero(got))
                rows_got = ok_rows[got]
                self.status.add(
                    self.index[spec.node],
                    rows_got + first,
                    values["Torque"][got],
                    frames.t_ns[rows_got],
                    values["Position"][got],
                    values["Velocity"][got],
                    values["State"][got],
                )
        self.total += frames.count
        self.invalid += int(np.count_nonzero(~valid))
        return True

    def result(self) -> FrameAudit:
        """The audit of every block added (each node's values joined in log order)."""
        n = len(self.index)
        cmd = [self.cmd.take(i, (np.float64, np.int64)) for i in range(n)]
        kinds = (np.float64, np.int64, np.float64, np.float64, np.int64)
        status = [self.status.take(i, kinds) for i in range(n)]
        return FrameAudit(
            frames=self.total,
            undecodable=self.total - self.decoded,
            commands=self.n_cmd,
            statuses=self.n_status,
            commanded=[c[0] for c in cmd],
            control=[c[1] for c in cmd],
            applied=[s[0] for s in status],
            applied_t_ns=[s[1] for s in status],
            invalid=self.invalid,
            position=[s[2] for s in status],
            velocity=[s[3] for s in status],
            state=[s[4] for s in status],
        )


def _batch_audit(
    log: SessionLog, codec: Codec, nodes: list[int], *, release: bool = False
) -> FrameAudit:
    frames = can_channel.columns(log)
    if frames.count == 0:
        return _frame_by_frame_audit(log, codec, nodes)
    decode = BatchDecode(codec, nodes)
    if not decode.add(frames):
        return _frame_by_frame_audit(log, codec, nodes)
    if release:  # the columns go before the values are joined: a long log's peak
        can_channel.release(log)
        del frames
    return decode.result()


def audit_key(nodes: list[int], *, batch: bool = True) -> str:
    """Where :func:`frame_audit` keeps the audit of ``nodes`` in ``log.cache``."""
    return f"frame_audit {nodes} {'batch' if batch else 'frame by frame'}"


__all__ = [
    "BatchDecode",
    "CanFields",
    "FrameAudit",
    "audit_key",
    "can_fields",
    "frame_audit",
    "frame_problem",
    "log_frames",
    "valid_frame_blocks",
    "valid_frames",
    "valid_mask",
]
