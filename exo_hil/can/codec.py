"""The one codec: typed :mod:`exo_hil.can.messages` <-> ``can.Message``, built from a DBC.

The controller side and the drive-firmware emulator share it. The DBC
(``dbc/exo.dbc`` for CAN FD, ``dbc/exo_classic.dbc`` for classic CAN) fixes ids,
layouts, scaling and ranges; the codec adds the E2E CRC (:mod:`exo_hil.can.e2e`)
and the checks cantools does not do on decoding.

Two equivalent paths exist:

- the *reference* path runs cantools (``Message.encode(strict=True)`` /
  ``Message.decode``);
- the *fast* path (the default) is precompiled at load time from the same cantools
  database (:mod:`exo_hil.can._fastpath`): one straight-line function per message
  packs / unpacks a frame as one Python ``int`` with shifts, with the start bits,
  masks, scales, offsets, ranges and enum sets of the cantools signals as
  constants. The property tests prove it bit-identical to cantools for every
  message of both DBCs.

The codec accepts DBCs whose messages follow the exo-hil naming (``Sync``,
``DriveStatus_N3``, ``TorqueCommand_N1_N2`` ...), use 11-bit ids, little-endian
signals without multiplexing, and start with the E2E ``CRC`` and ``Counter``
signals; anything else is a :class:`~exo_hil.errors.DbcError` at load time.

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

import importlib.resources
import logging
import os
import re
import struct
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import can
import cantools
import cantools.database

from exo_hil.can._fastpath import PackFn, UnpackFn, compile_pack, compile_unpack, raw_range
from exo_hil.can.e2e import CounterMonitor, e2e_crc_function
from exo_hil.can.errors import (
    CrcError,
    DbcError,
    DlcError,
    EncodeError,
    FrameFormatError,
    RangeError,
    UnknownFrameError,
)
from exo_hil.can.messages import (
    MAX_NODES,
    ControlWord,
    DriveState,
    DriveStatus,
    Emergency,
    EStop,
    FaultBits,
    Heartbeat,
    Message,
    Param,
    ParamRequest,
    ParamResponse,
    ParamStatus,
    StopReason,
    Sync,
    TorqueCommand,
    TorqueSetpoint,
)

__all__ = ["SHIPPED_DBCS", "Codec"]

_log = logging.getLogger(__name__)

SHIPPED_DBCS = ("exo.dbc", "exo_classic.dbc")

_KINDS = {
    "EStop": EStop,
    "Sync": Sync,
    "TorqueCommand": TorqueCommand,
    "DriveStatus": DriveStatus,
    "Heartbeat": Heartbeat,
    "Emergency": Emergency,
    "ParamRequest": ParamRequest,
    "ParamResponse": ParamResponse,
}
_NAME_RE = re.compile(r"^(?P<kind>[A-Za-z]+)(?:_N(?P<node>\d+))?(?:_N\d+)*$")
_SLOT_RE = re.compile(r"^Node(?P<node>\d+)_(?P<field>Torque|Control)$")
_E2E = ("CRC", "Counter")
_F32 = struct.Struct("<f")
_U32 = struct.Struct("<I")
_CONTROL = {int(c): c for c in ControlWord}
_STATE = {int(c): c for c in DriveState}
_FAULTS = {i: FaultBits(i) for i in range(256)}


@dataclass(frozen=True, slots=True)
class _Sig:
    """One signal, precompiled for the fast path."""

    name: str
    start: int
    length: int
    mask: int
    signed: bool
    is_float: bool
    integer: bool  # raw -> scaled keeps an int (cantools Identity/LinearInteger)
    scale: float
    offset: float
    minimum: float | None
    maximum: float | None
    tol: float  # cantools' strict-encode tolerance |scale| * 1e-6
    raw_lo: int
    raw_hi: int
    bits_lo: int
    bits_hi: int
    choices: frozenset[int] | None
    unit: str


@dataclass(frozen=True, slots=True)
class _Spec:
    """One DBC message with what the codec needs to map it."""

    frame_id: int
    name: str
    kind: str
    node: int  # 0 for broadcast messages
    slots: tuple[int, ...]  # TorqueCommand node slots, else ()
    is_fd: bool
    brs: bool
    length: int
    data_id: int
    crc_bytes: int
    crc: Callable[[bytes | bytearray], int]  # E2E CRC of the payload after the CRC field
    sigs: tuple[_Sig, ...]
    db_message: Any
    pack: PackFn
    unpack: UnpackFn
    slot_keys: tuple[tuple[int, str, str], ...]  # (node, torque key, control key)


def _compile_signal(sig: Any, msg_name: str) -> _Sig:
    conv = sig.conversion
    scale = float(conv.scale)
    offset = float(conv.offset)
    integer = not sig.is_float and type(conv).__name__ in {
        "IdentityConversion",
        "LinearIntegerConversion",
    }
    if type(conv).__name__ == "NamedSignalConversion":
        integer = not sig.is_float and float(scale).is_integer() and float(offset).is_integer()
    bits_lo = -(1 << (sig.length - 1)) if sig.is_signed else 0
    bits_hi = (1 << (sig.length - 1)) - 1 if sig.is_signed else (1 << sig.length) - 1
    raw_lo, raw_hi = raw_range(sig)
    choices = frozenset(int(k) for k in sig.choices) if sig.choices else None
    if sig.byte_order != "little_endian":
        raise DbcError(f"signal {sig.name!r} of {msg_name!r} is big-endian")
    return _Sig(
        name=sig.name,
        start=sig.start,
        length=sig.length,
        mask=(1 << sig.length) - 1,
        signed=bool(sig.is_signed),
        is_float=bool(sig.is_float),
        integer=integer,
        scale=scale,
        offset=offset,
        minimum=sig.minimum,
        maximum=sig.maximum,
        tol=abs(scale) * 1e-6,
        raw_lo=raw_lo,
        raw_hi=raw_hi,
        bits_lo=bits_lo,
        bits_hi=bits_hi,
        choices=choices,
        unit=sig.unit or "",
    )


def _read_dbc(dbc: str | os.PathLike[str]) -> tuple[str, str]:
    """Return (source label, text) of a shipped DBC name or a path."""
    text_name = os.fspath(dbc)
    if text_name in SHIPPED_DBCS:
        try:
            return text_name, importlib.resources.files("dbc").joinpath(text_name).read_text()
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
        specs: list[_Spec] = []
        for m in database.messages:
            specs.append(self._spec(m))
        if not specs:
            raise DbcError(f"DBC {source!r} has no messages")
        fd_flags = {s.is_fd for s in specs}
        if len(fd_flags) != 1:
            raise DbcError(f"DBC {source!r} mixes CAN FD and classic messages")
        self.is_fd: bool = fd_flags.pop()
        widths = {s.sigs[[g.name for g in s.sigs].index("Counter")].length for s in specs}
        if len(widths) != 1:
            raise DbcError(f"DBC {source!r}: Counter signals of different widths {widths}")
        self.counter_modulus: int = 1 << widths.pop()
        self.fast = fast
        self._by_id: dict[int, _Spec] = {s.frame_id: s for s in specs}
        self._by_kind: dict[tuple[str, int], _Spec] = {}
        self._cmd_by_node: dict[int, _Spec] = {}
        self._slot_keys: dict[int, tuple[str, str]] = {}
        self._cmd_template: dict[int, dict[str, float | int]] = {}
        for s in specs:
            if s.kind == "TorqueCommand":
                template: dict[str, float | int] = {"Counter": 0}
                for n, tkey, ckey in s.slot_keys:
                    self._cmd_by_node[n] = s
                    self._slot_keys[n] = (tkey, ckey)
                    template[tkey] = 0.0
                    template[ckey] = int(ControlWord.DISABLE)
                self._cmd_template[s.frame_id] = template
            else:
                self._by_kind[(s.kind, s.node)] = s
        self._to_values: dict[type, Callable[[Any, _Spec], dict[str, float | int]]] = {
            EStop: _v_estop,
            Sync: _v_sync,
            DriveStatus: _v_status,
            Heartbeat: _v_heartbeat,
            Emergency: _v_emergency,
            ParamRequest: _v_preq,
            ParamResponse: _v_presp,
        }

    # -- construction -------------------------------------------------------------
    @classmethod
    def load(cls, dbc: str | os.PathLike[str] = "exo.dbc", *, fast: bool = True) -> Codec:
        """Load a shipped DBC (``"exo.dbc"``, ``"exo_classic.dbc"``) or a DBC file path."""
        source, text = _read_dbc(dbc)
        try:
            database = cantools.database.load_string(text, database_format="dbc", strict=True)
        except Exception as err:  # cantools raises many types on bad input
            first = str(err).strip().splitlines()[0] if str(err).strip() else type(err).__name__
            raise DbcError(f"DBC {source!r} is malformed: {first}") from err
        if not isinstance(database, cantools.database.can.Database):
            raise DbcError(f"DBC {source!r} is not a CAN database")
        _log.debug("loaded DBC %s (%d messages)", source, len(database.messages))
        return cls(database, text, source=source, fast=fast)

    def _spec(self, m: Any) -> _Spec:
        match = _NAME_RE.match(m.name)
        kind = match.group("kind") if match else ""
        if kind not in _KINDS:
            raise DbcError(f"DBC {self.source!r}: message {m.name!r} is not an exo-hil message")
        if m.is_extended_frame or m.frame_id > 0x7FF:
            raise DbcError(f"DBC {self.source!r}: message {m.name!r} has a non-11-bit id")
        if m.is_multiplexed():
            raise DbcError(f"DBC {self.source!r}: message {m.name!r} is multiplexed")
        names = [s.name for s in m.signals]
        for required in _E2E:
            if required not in names:
                raise DbcError(f"DBC {self.source!r}: message {m.name!r} lacks signal {required}")
        node = int(match.group("node")) if match and match.group("node") else 0
        slots: tuple[int, ...] = ()
        if kind == "TorqueCommand":
            slots = tuple(
                sorted({int(mm.group("node")) for n in names if (mm := _SLOT_RE.match(n))})
            )
        attrs = m.dbc.attributes if m.dbc is not None else {}
        data_id = int(attrs["E2EDataID"].value) if "E2EDataID" in attrs else m.frame_id
        brs = bool(m.is_fd)
        if "CANFD_BRS" in attrs:
            brs = bool(m.is_fd) and str(attrs["CANFD_BRS"].value) in {"1", "True"}
        crc_sig = m.get_signal_by_name("CRC")
        if crc_sig.start != 0 or crc_sig.length % 8:
            raise DbcError(f"DBC {self.source!r}: CRC of {m.name!r} must start at bit 0")
        sigs = tuple(_compile_signal(s, m.name) for s in m.signals)
        name = m.name

        def enc_fail(i: int, v: Any) -> Exception:
            return _encode_range(name, sigs[i], v)

        def dec_range(i: int, r: Any) -> Exception:
            g = sigs[i]
            return _decode_range(name, g, r if g.is_float else r * g.scale + g.offset)

        def dec_choice(i: int, r: Any) -> Exception:
            return _bad_choice(name, sigs[i], r)

        signals = list(m.signals)
        return _Spec(
            frame_id=m.frame_id,
            name=m.name,
            kind=kind,
            node=node,
            slots=slots,
            is_fd=bool(m.is_fd),
            brs=brs,
            length=m.length,
            data_id=data_id,
            crc_bytes=crc_sig.length // 8,
            crc=e2e_crc_function(data_id, fd=crc_sig.length == 16),
            sigs=sigs,
            db_message=m,
            pack=compile_pack(signals, "CRC", enc_fail),
            unpack=compile_unpack(signals, dec_range, dec_choice),
            slot_keys=tuple((n, f"Node{n}_Torque", f"Node{n}_Control") for n in slots),
        )

    # -- queries ------------------------------------------------------------------
    def command_frame_nodes(self, frame_id: int) -> tuple[int, ...]:
        """The node slots a TorqueCommand frame carries (() for any other id)."""
        spec = self._by_id.get(frame_id)
        return spec.slots if spec is not None else ()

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

    def message_name(self, frame_id: int) -> str:
        """The DBC name of ``frame_id`` (``UnknownFrameError`` if none)."""
        return self._spec_for(frame_id).name

    def counter_monitor(self, window: int | None = None) -> CounterMonitor:
        """A fresh :class:`CounterMonitor` for this profile's counter modulus."""
        return CounterMonitor(self.counter_modulus, window)

    def _spec_for(self, frame_id: int) -> _Spec:
        spec = self._by_id.get(frame_id)
        if spec is None:
            raise UnknownFrameError(
                f"Unknown frame id 0x{frame_id:03X}: not a message of DBC {self.source!r}."
            )
        return spec

    # -- encoding -----------------------------------------------------------------
    def encode(self, msg: Message) -> list[can.Message]:
        """Encode a typed message into its frame(s); raises :class:`EncodeError`."""
        out = []
        for spec, values in self._frames_of(msg):
            data = self._pack_fast(spec, values) if self.fast else self._pack_ref(spec, values)
            out.append(self._frame(spec, data))
        return out

    def encode_reference(self, msg: Message) -> list[can.Message]:
        """Like :meth:`encode`, through cantools ``encode(strict=True)``."""
        return [self._frame(s, self._pack_ref(s, v)) for s, v in self._frames_of(msg)]

    def encode_signals(self, frame_id: int, values: Mapping[str, float | int]) -> bytes:
        """Pack physical signal ``values`` (CRC excluded, computed here) for ``frame_id``."""
        spec = self._spec_for(frame_id)
        return self._pack_fast(spec, values) if self.fast else self._pack_ref(spec, values)

    def _frame(self, spec: _Spec, data: bytes) -> can.Message:
        return can.Message(
            arbitration_id=spec.frame_id,
            is_extended_id=False,
            data=data,
            dlc=spec.length,
            is_fd=spec.is_fd,
            bitrate_switch=spec.brs,
        )

    def _frames_of(self, msg: Message) -> list[tuple[_Spec, dict[str, float | int]]]:
        if isinstance(msg, TorqueCommand):
            return self._command_values(msg)
        conv = self._to_values.get(type(msg))
        if conv is None:
            raise EncodeError(f"cannot encode {type(msg).__name__}: not an exo-hil message")
        node = getattr(msg, "node", 0)
        spec = self._by_kind.get((type(msg).__name__, node))
        if spec is None:
            raise EncodeError(
                f"cannot encode {type(msg).__name__} for node {node}: expected a node in "
                f"1..{MAX_NODES}"
            )
        values = conv(msg, spec)
        values["Counter"] = msg.counter
        return [(spec, values)]

    def _command_values(self, msg: TorqueCommand) -> list[tuple[_Spec, dict[str, float | int]]]:
        groups: dict[int, tuple[_Spec, dict[str, float | int]]] = {}
        seen: set[int] = set()
        for sp in msg.setpoints:
            spec = self._cmd_by_node.get(sp.node)
            if spec is None:
                raise EncodeError(
                    f"TorqueCommand setpoint for node {sp.node}: expected a node in 1..{MAX_NODES}"
                )
            if sp.node in seen:
                raise EncodeError(f"TorqueCommand has two setpoints for node {sp.node}")
            seen.add(sp.node)
            entry = groups.get(spec.frame_id)
            if entry is None:
                values = self._cmd_template[spec.frame_id].copy()
                values["Counter"] = msg.counter
                entry = groups[spec.frame_id] = (spec, values)
            tkey, ckey = self._slot_keys[sp.node]
            entry[1][tkey] = sp.torque_nm
            entry[1][ckey] = int(sp.control)
        if not groups:
            raise EncodeError("TorqueCommand has no setpoints")
        return [groups[k] for k in sorted(groups)]

    @staticmethod
    def _pack_fast(spec: _Spec, values: Mapping[str, float | int]) -> bytes:
        try:
            acc = spec.pack(values)
        except KeyError as err:
            raise EncodeError(f"signal {err} of {spec.name} has no value") from None
        except (OverflowError, ValueError, TypeError) as err:
            if isinstance(err, EncodeError):
                raise
            raise EncodeError(f"cannot encode {spec.name}: {err}") from err
        return _seal(spec, acc.to_bytes(spec.length, "little"))

    def _pack_ref(self, spec: _Spec, values: Mapping[str, float | int]) -> bytes:
        data = dict(values)
        data["CRC"] = 0
        try:
            raw = spec.db_message.encode(data, scaling=True, padding=False, strict=True)
        except KeyError as err:
            raise EncodeError(f"signal {err} of {spec.name} has no value") from None
        except Exception as err:  # cantools EncodeError, ValueError, OverflowError...
            raise EncodeError(f"cannot encode {spec.name}: {err}") from err
        return _seal(spec, bytes(raw))

    # -- decoding -----------------------------------------------------------------
    def decode(self, frame: can.Message) -> Message:
        """Decode and check one frame; raises a ``FrameError`` subclass on any failure."""
        spec = self._check_frame(frame)
        if self.fast:
            return self._to_message(spec, spec.unpack(frame.data))
        return self._to_message(spec, self._scale_checked(spec, self._unpack_ref(spec, frame)))

    def decode_reference(self, frame: can.Message) -> Message:
        """Like :meth:`decode`, unpacking through cantools ``Message.decode``."""
        spec = self._check_frame(frame)
        return self._to_message(spec, self._scale_checked(spec, self._unpack_ref(spec, frame)))

    def decode_signals(self, frame: can.Message) -> dict[str, float | int]:
        """Check ``frame`` and return its physical signal values by DBC name."""
        spec = self._check_frame(frame)
        return spec.unpack(frame.data)

    def _check_frame(self, frame: can.Message) -> _Spec:
        if frame.is_error_frame or frame.is_remote_frame or frame.is_extended_id:
            what = (
                "an error frame"
                if frame.is_error_frame
                else "a remote frame"
                if frame.is_remote_frame
                else "a 29-bit id"
            )
            raise FrameFormatError(
                f"Frame 0x{frame.arbitration_id:X}: expected an 11-bit data frame, got {what}."
            )
        spec = self._spec_for(frame.arbitration_id)
        if bool(frame.is_fd) != spec.is_fd:
            want, got = ("CAN FD", "classic") if spec.is_fd else ("classic", "CAN FD")
            raise FrameFormatError(
                f"Frame format of message {spec.name} (0x{spec.frame_id:03X}): expected "
                f"{want}, got {got}."
            )
        data = frame.data
        if len(data) != spec.length:
            raise DlcError(
                f"Payload length of message {spec.name} (0x{spec.frame_id:03X}): expected "
                f"{spec.length} bytes, got {len(data)}."
            )
        k = spec.crc_bytes
        got_crc = int.from_bytes(data[:k], "little")
        want_crc = spec.crc(data[k:])
        if got_crc != want_crc:
            raise CrcError(
                f"E2E CRC of message {spec.name} (0x{spec.frame_id:03X}, data id "
                f"0x{spec.data_id:04X}): expected 0x{want_crc:0{2 * k}X}, "
                f"got 0x{got_crc:0{2 * k}X}."
            )
        return spec

    @staticmethod
    def _unpack_fast(spec: _Spec, data: bytes | bytearray) -> dict[str, int | float]:
        acc = int.from_bytes(data, "little")
        out: dict[str, int | float] = {}
        for s in spec.sigs:
            raw = (acc >> s.start) & s.mask
            if s.is_float:
                out[s.name] = _F32.unpack(_U32.pack(raw))[0]
            else:
                if s.signed and raw >> (s.length - 1):
                    raw -= 1 << s.length
                out[s.name] = raw
        return out

    @staticmethod
    def _unpack_ref(spec: _Spec, frame: can.Message) -> dict[str, int | float]:
        decoded = spec.db_message.decode(bytes(frame.data), decode_choices=False, scaling=False)
        return dict(decoded)

    @staticmethod
    def _scale_checked(spec: _Spec, raw: Mapping[str, int | float]) -> dict[str, int | float]:
        out: dict[str, int | float] = {}
        for s in spec.sigs:
            r = raw[s.name]
            if s.is_float:
                if (
                    r != r
                    or (s.minimum is not None and r < s.minimum)
                    or (s.maximum is not None and r > s.maximum)
                ):
                    raise _decode_range(spec.name, s, r)
                out[s.name] = r
                continue
            r = int(r)
            if s.choices is not None:
                if r not in s.choices:
                    raise _bad_choice(spec.name, s, r)
            elif r < s.raw_lo or r > s.raw_hi:
                raise _decode_range(spec.name, s, r * s.scale + s.offset)
            out[s.name] = r if s.integer else r * s.scale + s.offset
        return out

    def _to_message(self, spec: _Spec, v: Mapping[str, int | float]) -> Message:
        kind = spec.kind
        ctr = int(v["Counter"])
        node = spec.node
        if kind == "TorqueCommand":
            cw = _CONTROL
            return TorqueCommand(
                ctr,
                tuple(
                    [TorqueSetpoint(n, float(v[t]), cw[int(v[c])]) for n, t, c in spec.slot_keys]
                ),
            )
        if kind == "DriveStatus":
            if "Faults" in v:
                faults = _faults(int(v["Faults"]))
            else:
                faults = FaultBits.INTERNAL if v["FaultPresent"] else FaultBits.NONE
            return DriveStatus(
                node,
                float(v["Position"]),
                float(v["Velocity"]),
                float(v["Torque"]),
                _STATE[int(v["State"])],
                faults,
                int(v["CommandCounter"]),
                ctr,
            )
        if kind == "Sync":
            return Sync(counter=ctr)
        if kind == "EStop":
            return EStop(reason=StopReason(int(v["Reason"])), counter=ctr)
        if kind == "Heartbeat":
            return Heartbeat(
                node=node, state=_STATE[int(v["State"])], defects=int(v["Defects"]), counter=ctr
            )
        if kind == "Emergency":
            return Emergency(
                node=node,
                faults=_faults(int(v["Faults"])),
                state=_STATE[int(v["State"])],
                error_code=int(v["ErrorCode"]),
                counter=ctr,
            )
        if kind == "ParamRequest":
            return ParamRequest(
                node=node,
                param=Param(int(v["Param"])),
                write=bool(v["Write"]),
                value=float(v["Value"]),
                counter=ctr,
            )
        return ParamResponse(
            node=node,
            param=Param(int(v["Param"])),
            status=ParamStatus(int(v["Status"])),
            value=float(v["Value"]),
            counter=ctr,
        )


def _faults(raw: int) -> FaultBits:
    hit = _FAULTS.get(raw)
    return FaultBits(raw) if hit is None else hit


def _seal(spec: _Spec, data: bytes) -> bytes:
    k = spec.crc_bytes
    crc = spec.crc(data[k:])
    return crc.to_bytes(k, "little") + data[k:]


def _encode_range(msg: str, s: _Sig, v: float) -> EncodeError:
    unit = f" {s.unit}" if s.unit else ""
    return EncodeError(
        f"Expected signal {s.name} of message {msg} in [{s.minimum}, {s.maximum}]{unit}, got {v}."
    )


def _decode_range(msg: str, s: _Sig, v: float) -> RangeError:
    unit = f" {s.unit}" if s.unit else ""
    return RangeError(
        f"Signal {s.name} of message {msg}: expected a value in [{s.minimum}, "
        f"{s.maximum}]{unit}, got {v}."
    )


def _bad_choice(msg: str, s: _Sig, r: int) -> RangeError:
    return RangeError(
        f"Signal {s.name} of message {msg}: expected one of {sorted(s.choices or ())}, got {r}."
    )


def _v_estop(m: EStop, spec: _Spec) -> dict[str, float | int]:
    return {"Reason": int(m.reason)}


def _v_sync(m: Sync, spec: _Spec) -> dict[str, float | int]:
    return {}


def _v_status(m: DriveStatus, spec: _Spec) -> dict[str, float | int]:
    out: dict[str, float | int] = {
        "CommandCounter": m.command_counter,
        "Position": m.position_rad,
        "Velocity": m.velocity_rad_s,
        "Torque": m.torque_nm,
        "State": int(m.state),
    }
    if spec.sigs and any(s.name == "Faults" for s in spec.sigs):
        out["Faults"] = int(m.faults)
    else:
        out["FaultPresent"] = 1 if int(m.faults) else 0
    return out


def _v_heartbeat(m: Heartbeat, spec: _Spec) -> dict[str, float | int]:
    return {"State": int(m.state), "Defects": m.defects}


def _v_emergency(m: Emergency, spec: _Spec) -> dict[str, float | int]:
    return {"Faults": int(m.faults), "State": int(m.state), "ErrorCode": m.error_code}


def _v_preq(m: ParamRequest, spec: _Spec) -> dict[str, float | int]:
    return {"Param": int(m.param), "Write": int(m.write), "Value": m.value}


def _v_presp(m: ParamResponse, spec: _Spec) -> dict[str, float | int]:
    return {"Param": int(m.param), "Status": int(m.status), "Value": m.value}
