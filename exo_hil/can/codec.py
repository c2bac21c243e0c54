"""The one codec: typed :mod:`exo_hil.can.messages` <-> ``can.Message``, built from a DBC.

The controller side and the drive-firmware emulator share it. The DBC
(``dbc/exo.dbc`` for CAN FD, ``dbc/exo_classic.dbc`` for classic CAN) fixes ids,
layouts, scaling and ranges; the codec adds the E2E CRC (:mod:`exo_hil.can.e2e`)
and the checks cantools does not do on decoding.

Which typed field travels in which signal, and how it converts, is written once, in
:mod:`exo_hil.can.table`; every path below is built from that table and the DBC
(:mod:`exo_hil.can.spec`). Two equivalent paths exist:

- the *reference* path runs cantools (``Message.encode(strict=True)`` /
  ``Message.decode``) on the table's ``{signal: value}`` view of a message;
- the *fast* path (the default) is precompiled at load time from the same cantools
  database (:mod:`exo_hil.can._fastpath`): per message one straight-line encoder
  (typed fields in, finished ``can.Message`` with E2E CRC out) and one decoder
  (payload in, DLC / CRC / range / enum checked typed message out), over a
  ``struct.Struct`` layout of the byte-aligned signals with the narrow ones packed
  by shifts, with the start bits, masks, scales, offsets, ranges and enum sets of
  the cantools signals as constants. No dict of signal values is built on this
  path. The property tests prove it bit-identical to cantools for every message of
  both DBCs, at and beyond every range.

The codec adds to cantools strict encoding one check: a NaN float signal is an
``EncodeError`` on both paths (cantools lets NaN through; decoding rejects it).

The codec accepts DBCs whose messages follow the exo-hil naming (``Sync``,
``DriveStatus_N3``, ``TorqueCommand_N1_N2`` ...), use 11-bit ids, little-endian
signals without multiplexing, and start with the E2E ``CRC`` and ``Counter``
signals, with exactly the signals of the type's table entry; anything else is a
:class:`~exo_hil.errors.DbcError` at load time.

Decoding is stateless and raises a :class:`~exo_hil.errors.FrameError` subclass
(:mod:`exo_hil.can.errors`) naming the failed check; alive-counter sequencing is
the receiver's job (:class:`exo_hil.can.e2e.CounterMonitor`).

Mapping notes:

- ``TorqueCommand``: a frame carries fixed node slots (FD: nodes 1..8 in 0x100;
  classic: 0x100 nodes 1-2, 0x101 3-4, 0x102 5-6, 0x103 7-8). Encoding emits the
  frames whose slots contain at least one of ``msg.setpoints``, filling missing
  slots with 0 N·m / ``DISABLE``, each frame with ``msg.counter``. Decoding one
  frame gives all of that frame's slots in node order.
- Classic ``DriveStatus`` has a one-bit fault flag: encoding sets it when any
  :class:`FaultBits` is set; decoding reports ``FaultBits.INTERNAL`` when set (the
  exact bits come in the drive's ``Emergency`` frame). Its precision is reduced
  (position 0.5 mrad, velocity 5 mrad/s, torque 0.01 N·m, command counter 4 bits).
- Parameter values are IEEE float32.
"""

from __future__ import annotations

import functools
import hashlib
import logging
import math
import os
import struct
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import can
import cantools
import cantools.database

from exo_hil.can.columns import ColumnDecoder
from exo_hil.can.e2e import CounterMonitor
from exo_hil.can.errors import (
    DbcError,
    EncodeError,
    FrameFormatError,
    UnknownFrameError,
)
from exo_hil.can.messages import MAX_NODES, Message
from exo_hil.can.spec import (
    MessageSpec,
    bad_choice_error,
    compile_message,
    crc_error,
    decode_range_error,
    encode_range_error,
    length_error,
    reserved_error,
)
from exo_hil.can.table import COUNTER, CRC, entry_of
from exo_hil.can.typed import TypedEncoder, no_node, typed_encoders
from exo_hil.data import shipped

__all__ = ["SHIPPED_DBCS", "Codec"]

_log = logging.getLogger(__name__)

SHIPPED_DBCS = ("exo.dbc", "exo_classic.dbc")

#: the codecs built so far in this process, by (source, DBC text, fast)
_LOADED: dict[tuple[str, str, bool], Codec] = {}
_LOADED_MAX = 8


def _read_dbc(dbc: str | os.PathLike[str]) -> tuple[str, str]:
    """Return (source label, text) of a shipped DBC name or a path."""
    text_name = os.fspath(dbc)
    if text_name in SHIPPED_DBCS:
        try:
            return text_name, shipped("dbc").joinpath(text_name).read_text()
        except (OSError, ModuleNotFoundError) as err:
            raise DbcError(f"shipped DBC {text_name!r} cannot be read: {err}") from err
    path = Path(text_name)
    try:
        return str(path), path.read_text()
    except FileNotFoundError as err:
        raise DbcError(
            f"DBC {text_name!r} not found (expected one of {', '.join(SHIPPED_DBCS)} or a path)"
        ) from err
    except (OSError, UnicodeDecodeError) as err:
        raise DbcError(f"DBC {text_name!r} cannot be read: {err}") from err


class Codec:
    """Typed messages <-> ``can.Message`` for one DBC profile (FD or classic)."""

    def __init__(self, database: Any, dbc_text: str, *, source: str = "", fast: bool = True):
        self.database: cantools.database.can.Database = database
        self.dbc_text = dbc_text
        self.source = source
        specs = [compile_message(m, source) for m in database.messages]
        if not specs:
            raise DbcError(f"DBC {source!r} has no messages")
        fd_flags = {s.is_fd for s in specs}
        if len(fd_flags) != 1:
            raise DbcError(f"DBC {source!r} mixes CAN FD and classic messages")
        self.is_fd: bool = fd_flags.pop()
        widths = {g.length for s in specs for g in s.sigs if g.name == COUNTER}
        if len(widths) != 1:
            raise DbcError(f"DBC {source!r}: Counter signals of different widths {widths}")
        self.counter_modulus: int = 1 << widths.pop()
        self.fast = fast
        self._by_id: dict[int, MessageSpec] = {s.frame_id: s for s in specs}
        self._by_kind: dict[tuple[str, int], MessageSpec] = {}
        self._cmd_by_node: dict[int, MessageSpec] = {}
        for s in specs:
            if s.slots:
                self._cmd_by_node.update(dict.fromkeys(s.slots, s))
            else:
                self._by_kind[(s.kind, s.node)] = s
        self._encoders: dict[type, TypedEncoder] = typed_encoders(specs)

    # -- construction -------------------------------------------------------------
    @classmethod
    def load(cls, dbc: str | os.PathLike[str] = "exo.dbc", *, fast: bool = True) -> Codec:
        """Load a shipped DBC (``"exo.dbc"``, ``"exo_classic.dbc"``) or a DBC file path.

        A codec is immutable, so one is built per DBC text and process and shared
        (building one compiles ~40 message functions: 0.3 s on the development VM).
        """
        source, text = _read_dbc(dbc)
        return cls.from_text(text, source=source, fast=fast)

    @classmethod
    def from_text(cls, text: str, *, source: str, fast: bool = True) -> Codec:
        """The codec of DBC ``text`` (e.g. one attached to a session log); ``source``
        names it in error messages. Shared per process like :meth:`load`'s."""
        key = (source, text, fast)
        codec = _LOADED.get(key)
        if codec is None:
            codec = _LOADED[key] = cls._build(source, text, fast)
            if len(_LOADED) > _LOADED_MAX:
                del _LOADED[next(iter(_LOADED))]  # the oldest
        return codec

    @classmethod
    def _build(cls, source: str, text: str, fast: bool) -> Codec:
        try:
            database = cantools.database.load_string(text, database_format="dbc", strict=True)
        except Exception as err:  # cantools raises many types on bad input
            first = str(err).strip().splitlines()[0] if str(err).strip() else type(err).__name__
            raise DbcError(f"DBC {source!r} is malformed: {first}") from err
        if not isinstance(database, cantools.database.can.Database):
            raise DbcError(f"DBC {source!r} is not a CAN database")
        _log.debug("loaded DBC %s (%d messages)", source, len(database.messages))
        return cls(database, text, source=source, fast=fast)

    # -- queries ------------------------------------------------------------------
    def command_frame_nodes(self, frame_id: int) -> tuple[int, ...]:
        """The node slots a TorqueCommand frame carries (() for any other id)."""
        spec = self._by_id.get(frame_id)
        return spec.slots if spec is not None else ()

    @property
    def frame_ids(self) -> tuple[int, ...]:
        """Ids of every message of the DBC, ascending."""
        return tuple(sorted(self._by_id))

    @property
    def drive_frame_ids(self) -> frozenset[int]:
        """Ids of the frames the drives send (status, heartbeat, emergency, parameter
        response): every DBC message that ``Master`` does not send."""
        return frozenset(
            s.frame_id for s in self._by_id.values() if "Master" not in (s.db_message.senders or [])
        )

    @property
    def command_frame_ids(self) -> tuple[int, ...]:
        """Ids of the TorqueCommand frames, ascending."""
        return tuple(sorted({s.frame_id for s in self._cmd_by_node.values()}))

    def frame_id(self, kind: type | str, node: int = 0) -> int:
        """The frame id of message type ``kind`` (class or name) for ``node``.

        For ``TorqueCommand`` the id of the frame carrying ``node``'s slot.
        """
        name = kind if isinstance(kind, str) else kind.__name__
        spec = self._cmd_by_node.get(node) if name == "TorqueCommand" else None
        if spec is None:
            spec = self._by_kind.get((name, node))
        if spec is None:
            raise EncodeError(f"no {name} message for node {node} in DBC {self.source!r}")
        return spec.frame_id

    def torque_range(self, node: int) -> tuple[str, float, float]:
        """The command torque signal of ``node``'s slot and the range it can carry
        (name, minimum, maximum in N·m); ``EncodeError`` if no frame has the slot."""
        spec = self._cmd_by_node.get(node)
        if spec is None:
            raise EncodeError(f"no TorqueCommand slot for node {node} in DBC {self.source!r}")
        key = _slot_signal(spec, node, "torque_nm")
        sig = spec.db_message.get_signal_by_name(key)
        lo = -math.inf if sig.minimum is None else float(sig.minimum)
        hi = math.inf if sig.maximum is None else float(sig.maximum)
        return f"{spec.name}.{key}", lo, hi

    def message_name(self, frame_id: int) -> str:
        """The DBC name of ``frame_id`` (``UnknownFrameError`` if none)."""
        return self._spec_for(frame_id).name

    def column_decoder(self, frame_id: int) -> ColumnDecoder:
        """The batch decoder of message ``frame_id`` (:mod:`exo_hil.can.columns`).

        ``UnknownFrameError`` for an id the DBC does not define; ``ValueError`` for a
        message whose layout the batch decoder does not take (decode it frame by frame).
        """
        return ColumnDecoder(self._spec_for(frame_id))

    def counter_monitor(self, window: int | None = None) -> CounterMonitor:
        """A fresh :class:`CounterMonitor` for this profile's counter modulus."""
        return CounterMonitor(self.counter_modulus, window)

    # -- authentication support (exo_hil.can.secoc) ------------------------------------
    @property
    def authenticated_ids(self) -> frozenset[int]:
        """Ids of the frames that carry a MAC (CAN FD: SYNC, torque commands, parameter
        requests, session starts; none on classic CAN)."""
        return frozenset(s.frame_id for s in self._by_id.values() if s.mac_offset >= 0)

    def mac_span(self, frame_id: int) -> tuple[int, int, int]:
        """(CRC bytes, first MAC byte, MAC bytes) of an authenticated message."""
        spec = self._spec_for(frame_id)
        if spec.mac_offset < 0:
            raise EncodeError(f"message {spec.name} (0x{frame_id:03X}) carries no MAC")
        mac = next(g for g in spec.sigs if g.name == "MAC")
        return spec.crc_bytes, spec.mac_offset, mac.length // 8

    def crc_function(self, frame_id: int) -> Callable[[bytes | bytearray], int]:
        """``payload after the CRC field -> E2E CRC`` of message ``frame_id``."""
        return self._spec_for(frame_id).crc

    def reseal(self, frame: can.Message) -> None:
        """Recompute the E2E CRC of ``frame`` in place (after its MAC was written)."""
        spec = self._spec_for(frame.arbitration_id)
        k = spec.crc_bytes
        data = frame.data
        data[:k] = spec.crc(data[k:]).to_bytes(k, "little")

    def check_frame(self, frame: can.Message) -> None:
        """Check format, DLC, E2E CRC and reserved bits only (not the signal values)."""
        self._check_frame(frame)

    @functools.cached_property
    def protocol_digest(self) -> int:
        """First 32 bits of the SHA-256 of every layout of the DBC (ids, names, lengths,
        frame formats, and per signal its position, width, sign, scaling, range and
        values): master and drives compare it before any drive is enabled, so that a
        drive never runs a master built from another DBC (e.g. swapped node slots)."""
        h = hashlib.sha256(b"exo-hil protocol v1\0")
        for fid in sorted(self._by_id):
            spec = self._by_id[fid]
            h.update(f"{fid}:{spec.name}:{spec.length}:{int(spec.is_fd)}:{spec.data_id};".encode())
            for g in spec.sigs:
                choices = sorted(g.choices) if g.choices is not None else None
                h.update(
                    f"{g.name}:{g.start}:{g.length}:{int(g.signed)}:{int(g.is_float)}:"
                    f"{g.scale!r}:{g.offset!r}:{g.minimum!r}:{g.maximum!r}:{choices};".encode()
                )
        return int.from_bytes(h.digest()[:4], "big")

    def _spec_for(self, frame_id: int) -> MessageSpec:
        spec = self._by_id.get(frame_id)
        if spec is None:
            raise UnknownFrameError(
                f"Unknown frame id 0x{frame_id:03X}: not a message of DBC {self.source!r}."
            )
        return spec

    # -- encoding -----------------------------------------------------------------
    def encode(self, msg: Message) -> list[can.Message]:
        """Encode a typed message into its frame(s); raises :class:`EncodeError`."""
        if not self.fast:
            return self.encode_reference(msg)
        enc = self._encoders.get(msg.__class__)
        if enc is None:
            raise EncodeError(f"cannot encode {type(msg).__name__}: not an exo-hil message")
        try:
            return enc(msg)
        except EncodeError:
            raise
        except (AttributeError, OverflowError, ValueError, TypeError, struct.error) as err:
            raise EncodeError(f"cannot encode {type(msg).__name__}: {err}") from err

    def encode_reference(self, msg: Message) -> list[can.Message]:
        """Like :meth:`encode`, through cantools ``encode(strict=True)``."""
        return [self._frame(s, self._pack_ref(s, v)) for s, v in self._frames_of(msg)]

    def encode_signals(self, frame_id: int, values: Mapping[str, float | int]) -> bytes:
        """Pack physical signal ``values`` (CRC excluded, computed here) for ``frame_id``."""
        spec = self._spec_for(frame_id)
        return self._pack_fast(spec, values) if self.fast else self._pack_ref(spec, values)

    def _frame(self, spec: MessageSpec, data: bytes) -> can.Message:
        return can.Message(
            arbitration_id=spec.frame_id,
            is_extended_id=False,
            data=data,
            dlc=spec.length,
            is_fd=spec.is_fd,
            bitrate_switch=spec.brs,
        )

    def _frames_of(self, msg: Message) -> list[tuple[MessageSpec, dict[str, Any]]]:
        """The frames of ``msg`` as ``{signal: value}`` (the table's view), by spec."""
        entry = entry_of(type(msg))
        if entry is None:
            raise EncodeError(f"cannot encode {type(msg).__name__}: not an exo-hil message")
        if entry.slots is not None:
            return self._slot_values(msg)
        node = getattr(msg, "node", 0)
        spec = self._by_kind.get((entry.kind, node))
        if spec is None or spec.to_values is None:
            raise no_node(entry.kind, node)
        return [(spec, spec.to_values(msg))]

    def _slot_values(self, msg: Any) -> list[tuple[MessageSpec, dict[str, Any]]]:
        """A message with node slots (``TorqueCommand``) -> its frames' signal values."""
        entry = entry_of(type(msg))
        sm = entry.slots if entry is not None else None
        assert sm is not None
        groups: dict[int, tuple[MessageSpec, dict[str, Any]]] = {}
        seen: set[int] = set()
        for item in getattr(msg, sm.attribute):
            spec = self._cmd_by_node.get(item.node)
            if spec is None:
                raise EncodeError(
                    f"{_kind_of(msg)} {sm.item} for node {item.node}: expected a "
                    f"node in 1..{MAX_NODES}"
                )
            if item.node in seen:
                raise EncodeError(f"{_kind_of(msg)} has two {sm.attribute} for node {item.node}")
            seen.add(item.node)
            group = groups.get(spec.frame_id)
            if group is None:
                names = {g.name for g in spec.sigs}
                values: dict[str, Any] = {
                    k: v for k, v in spec.entry.constants.items() if k in names
                }
                values[COUNTER] = msg.counter
                for n in spec.slots:
                    for (_, sname, _), default in zip(sm.fields, sm.defaults, strict=True):
                        values[sm.pattern.format(n=n, name=sname)] = default
                group = groups[spec.frame_id] = (spec, values)
            for fname, sname, conv in sm.fields:
                value = _converter(conv.encode_expr("v"))(getattr(item, fname))
                group[1][sm.pattern.format(n=item.node, name=sname)] = value
        if not groups:
            raise EncodeError(f"{_kind_of(msg)} has no {sm.attribute}")
        return [groups[k] for k in sorted(groups)]

    @staticmethod
    def _pack_fast(spec: MessageSpec, values: Mapping[str, float | int]) -> bytes:
        try:
            return spec.pack(values)
        except KeyError as err:
            raise EncodeError(f"signal {err} of {spec.name} has no value") from None
        except (OverflowError, ValueError, TypeError) as err:
            if isinstance(err, EncodeError):
                raise
            raise EncodeError(f"cannot encode {spec.name}: {err}") from err

    def _pack_ref(self, spec: MessageSpec, values: Mapping[str, float | int]) -> bytes:
        data = {k: _plain(v) for k, v in values.items()}
        data[CRC] = 0
        for g in spec.sigs:  # cantools strict lets NaN through float signals; decode would not
            v = data.get(g.name)
            if g.is_float and isinstance(v, float) and v != v:
                raise encode_range_error(spec.name, g, v)
        try:
            raw = spec.db_message.encode(data, scaling=True, padding=False, strict=True)
        except KeyError as err:
            raise EncodeError(f"signal {err} of {spec.name} has no value") from None
        except Exception as err:  # cantools EncodeError, ValueError, OverflowError...
            raise EncodeError(f"cannot encode {spec.name}: {err}") from err
        k = spec.crc_bytes
        return spec.crc(raw[k:]).to_bytes(k, "little") + bytes(raw[k:])

    # -- decoding -----------------------------------------------------------------
    def decode(self, frame: can.Message) -> Message:
        """Decode and check one frame; raises a ``FrameError`` subclass on any failure."""
        if frame.is_error_frame or frame.is_remote_frame or frame.is_extended_id:
            raise _format_error(frame)
        spec = self._by_id.get(frame.arbitration_id)
        if spec is None:
            spec = self._spec_for(frame.arbitration_id)
        if not self.fast:
            return self.decode_reference(frame)
        if bool(frame.is_fd) != spec.is_fd:
            raise _fd_error(spec)
        msg: Message = spec.decode_frame(frame.data)
        return msg

    def decode_reference(self, frame: can.Message) -> Message:
        """Like :meth:`decode`, unpacking through cantools ``Message.decode``."""
        spec = self._check_frame(frame)
        return self._to_message(spec, self._scale_checked(spec, self._unpack_ref(spec, frame)))

    def decode_signals(self, frame: can.Message) -> dict[str, float | int]:
        """Check ``frame`` and return its physical signal values by DBC name."""
        if frame.is_error_frame or frame.is_remote_frame or frame.is_extended_id:
            raise _format_error(frame)
        spec = self._spec_for(frame.arbitration_id)
        if bool(frame.is_fd) != spec.is_fd:
            raise _fd_error(spec)
        return spec.unpack(frame.data)

    def _check_frame(self, frame: can.Message) -> MessageSpec:
        if frame.is_error_frame or frame.is_remote_frame or frame.is_extended_id:
            raise _format_error(frame)
        spec = self._spec_for(frame.arbitration_id)
        if bool(frame.is_fd) != spec.is_fd:
            raise _fd_error(spec)
        data = frame.data
        if len(data) != spec.length:
            raise length_error(spec.name, spec.frame_id, spec.length, len(data))
        k = spec.crc_bytes
        got_crc = int.from_bytes(data[:k], "little")
        want_crc = spec.crc(data[k:])
        if got_crc != want_crc:
            raise crc_error(spec.name, spec.frame_id, spec.data_id, k, got_crc, want_crc)
        rsv = int.from_bytes(data, "little") & spec.reserved_mask
        if rsv:
            raise reserved_error(spec.name, spec.frame_id, spec.reserved_mask, rsv)
        return spec

    @staticmethod
    def _unpack_ref(spec: MessageSpec, frame: can.Message) -> dict[str, int | float]:
        decoded = spec.db_message.decode(bytes(frame.data), decode_choices=False, scaling=False)
        return dict(decoded)

    @staticmethod
    def _scale_checked(spec: MessageSpec, raw: Mapping[str, int | float]) -> dict[str, int | float]:
        out: dict[str, int | float] = {}
        for s in spec.sigs:
            r = raw[s.name]
            if s.is_float:
                if (
                    r != r
                    or (s.minimum is not None and r < s.minimum)
                    or (s.maximum is not None and r > s.maximum)
                ):
                    raise decode_range_error(spec.name, s, r)
                out[s.name] = r
                continue
            r = int(r)
            if s.choices is not None:
                if r not in s.choices:
                    raise bad_choice_error(spec.name, s, r)
            elif r < s.raw_lo or r > s.raw_hi:
                raise decode_range_error(spec.name, s, r * s.scale + s.offset)
            out[s.name] = r if s.integer else r * s.scale + s.offset
        return out

    @staticmethod
    def _to_message(spec: MessageSpec, v: Mapping[str, int | float]) -> Message:
        msg: Message = spec.from_values(v)
        return msg


def _format_error(frame: can.Message) -> FrameFormatError:
    what = (
        "an error frame"
        if frame.is_error_frame
        else "a remote frame"
        if frame.is_remote_frame
        else "a 29-bit id"
    )
    return FrameFormatError(
        f"Frame 0x{frame.arbitration_id:X}: expected an 11-bit data frame, got {what}."
    )


def _fd_error(spec: MessageSpec) -> FrameFormatError:
    want, got = ("CAN FD", "classic") if spec.is_fd else ("classic", "CAN FD")
    return FrameFormatError(
        f"Frame format of message {spec.name} (0x{spec.frame_id:03X}): expected {want}, got {got}."
    )


def _plain(v: object) -> object:
    """``v`` as cantools takes it: an ``int`` subclass (enum, flag, bool) as ``int``."""
    return int(v) if isinstance(v, int) and type(v) is not int else v


def _kind_of(msg: object) -> str:
    return type(msg).__name__


@functools.cache
def _converter(expr: str) -> Callable[[Any], Any]:
    """The function of a table encode expression over ``v``."""
    fn: Callable[[Any], Any] = eval(f"lambda v: {expr}", {})
    return fn


def _slot_signal(spec: MessageSpec, node: int, field: str) -> str:
    """The DBC signal of slot field ``field`` of ``node`` in a slotted message."""
    sm = spec.entry.slots
    assert sm is not None
    sname = next(s for f, s, _ in sm.fields if f == field)
    return sm.pattern.format(n=node, name=sname)
