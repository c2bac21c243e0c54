"""``/controller``: ``exo_hil.Controller`` (``controller.proto``): the controller's
internals, one message per control cycle: the cycle, phase, control law, the time
of its update, and every entry of its ``info()`` (numbers as ``values``, a vector
such as ψ̂ row-major; a text as ``text``)."""

from __future__ import annotations

import struct
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from exo_hil.log import skeleton, wire
from exo_hil.log.file import SessionLog
from exo_hil.log.messages import Packed
from exo_hil.log.schema import message_class, project_schema

TOPIC = "/controller"
SCHEMA_NAME = "exo_hil.Controller"

_INFO_TAG = wire.tag(5, wire.LEN)
_VALUES_TAG = wire.tag(2, wire.LEN)


def schema_data() -> bytes:
    """The FileDescriptorSet of ``controller.proto``."""
    return project_schema("controller")


class ControllerEncoder:
    """Serialises ``exo_hil.Controller``.

    A controller's ``info()`` has the same keys, kinds and vector lengths every cycle.
    For each such layout the encoder compiles one function (:class:`_Layout`) that
    unpacks the values and packs every number in one ``struct.pack``, with each
    entry's key, name and length prefix as constants; the text entries follow, encoded
    once per combination of their values. A value of another kind or length than its
    layout's builds a new layout.
    """

    def __init__(self) -> None:
        self._tails: dict[tuple[str, str], bytes] = {}
        self._layouts: dict[tuple[str, ...], _Layout] = {}
        self._keys: list[str] = []
        self._layout = _Layout({})

    def encode(
        self,
        cycle: int,
        phase: str,
        controller: str,
        solve_time_s: float,
        info: Mapping[str, object],
    ) -> bytes:
        """One message; an info value is a number, a sequence of numbers or a text."""
        keys = list(info)
        if keys == self._keys:  # the same keys as the last cycle (compared in order)
            layout = self._layout
        else:
            known = self._layouts.get(tuple(keys))
            layout = known if known is not None else _Layout(info)
            self._layouts[tuple(keys)] = layout
            self._keys, self._layout = keys, layout
        try:
            body = layout.encode(cycle, solve_time_s, info.values())
        except (_LayoutChanged, TypeError, struct.error):  # another layout: build it
            layout = self._layouts[tuple(keys)] = self._layout = _Layout(info)
            body = layout.encode(cycle, solve_time_s, info.values())
        tail = self._tails.get((phase, controller))
        if tail is None:
            tail = wire.string_field(2, phase) + wire.string_field(3, controller)
            if len(self._tails) >= _CACHE:
                self._tails.clear()
            self._tails[phase, controller] = tail
        return body + tail


#: entries kept in a cache of encoded texts before it is emptied (texts that change
#: every cycle must not grow it without bound)
_CACHE = 256


class _LayoutChanged(Exception):
    """An info value no longer fits its layout."""


class _Layout:
    """The compiled encoder of one info layout: ``encode(cycle, solve_time_s,
    values)``, ``values`` in the layout's key order.

    Generated code, because it is the hot path of the log (one call a cycle): the
    values are unpacked into locals, every vector's length is checked (a wrong one
    would shift the numbers after it), and one ``struct.pack`` takes the constant
    prefixes, the numbers and the vectors (``*v``)."""

    def __init__(self, info: Mapping[str, object]) -> None:
        fmt = "<BQBd"  # cycle (fixed64, 1), solve time (double, 4)
        consts: dict[str, object] = {}
        args = ["0x09", "cycle", "0x21", "solve_time_s"]
        checks: list[str] = []
        text_at: list[int] = []
        self._text_names: list[bytes] = []
        for i, (key, value) in enumerate(info.items()):
            name = wire.string_field(1, key)
            if isinstance(value, str):
                text_at.append(i)
                self._text_names.append(name)
                continue
            is_list = isinstance(value, list | tuple)
            count = len(value) if isinstance(value, list | tuple) else 1
            body_len = len(name) + 1 + len(wire.varint(8 * count)) + 8 * count
            consts[f"p{i}"] = (
                _INFO_TAG + wire.varint(body_len) + name + _VALUES_TAG + wire.varint(8 * count)
            )
            fmt += f"{len(consts[f'p{i}'])}s{count}d"  # type: ignore[arg-type]
            args += [f"p{i}", f"*v{i}" if is_list else f"v{i}"]
            if is_list:
                checks.append(f"len(v{i}) != {count}")
        self._texts: dict[tuple[object, ...], bytes] = {}
        names = [f"v{i}" for i in range(len(info))]
        text_values = "(" + "".join(f"v{i}, " for i in text_at) + ")"
        lines = ["def encode(cycle, solve_time_s, values):"]
        if names:
            lines.append(f"    {', '.join(names)}, = values")
        if checks:
            lines.append(f"    if {' or '.join(checks)}:")
            lines.append("        raise changed")
        lines.append(f"    texts = cache.get({text_values})")
        lines.append("    if texts is None:")
        lines.append(f"        texts = text_part({text_values})")
        lines.append(f"    return pack({', '.join(args)}) + texts")
        namespace: dict[str, Any] = {
            **consts,
            "pack": struct.Struct(fmt).pack,
            "changed": _LayoutChanged,
            "cache": self._texts,
            "text_part": self._text_part,
        }
        exec("\n".join(lines), namespace)  # the source is built above from constants
        self.encode: Callable[[int, float, Iterable[object]], bytes] = namespace["encode"]

    def _text_part(self, values: tuple[object, ...]) -> bytes:
        """The text entries of ``values`` (kept for the next cycle)."""
        out = []
        for name, value in zip(self._text_names, values, strict=True):
            if not isinstance(value, str):
                raise _LayoutChanged
            body = name + wire.string_field(3, value)
            out.append(_INFO_TAG + wire.varint(len(body)) + body)
        if len(self._texts) >= _CACHE:
            self._texts.clear()
        texts = self._texts[values] = b"".join(out)
        return texts


@dataclass
class ControllerRecord:
    """One ``/controller`` message, decoded."""

    t_ns: int
    cycle: int
    phase: str
    controller: str
    solve_time_s: float
    info: dict[str, list[float] | str] = field(default_factory=dict)


def decode(data: bytes) -> object:
    """One message as an ``exo_hil.Controller`` object of the protobuf runtime."""
    return message_class(SCHEMA_NAME, schema_data()).FromString(data)


def record(t_ns: int, data: bytes) -> ControllerRecord:
    """One message as a :class:`ControllerRecord`."""
    m = message_class(SCHEMA_NAME, schema_data()).FromString(data)
    info: dict[str, list[float] | str] = {
        e.name: (e.text if e.text and not e.values else list(e.values)) for e in m.info
    }
    return ControllerRecord(t_ns, m.cycle, m.phase, m.controller, m.solve_time_s, info)


@dataclass
class ControllerSeries:
    """The ``/controller`` messages: per message its time, cycle, phase and control
    law, and the numeric info entries as (messages, values) arrays (an entry whose
    length changes along the log is left out)."""

    t_ns: NDArray[np.int64]
    phase: list[str]
    controller: list[str]
    values: dict[str, NDArray[np.float64]]


#: which info entries to read: a set of names, a test of a name, or None: every one
Keys = set[str] | Callable[[str], bool] | None


def selected(keys: Keys, name: str) -> bool:
    """Whether ``keys`` selects the entry ``name``."""
    if keys is None:
        return True
    return keys(name) if callable(keys) else name in keys


def read(log: SessionLog, keys: Keys = None) -> ControllerSeries:
    """Every ``/controller`` message (only the info entries ``keys`` selects, if
    given); damaged ones are counted in ``log.undecodable``.

    Columnar (:mod:`exo_hil.log.skeleton`): the messages of one info layout differ
    only in their numbers, so each entry's numbers are one slice of its layout's byte
    matrix; what no skeleton takes is parsed one message at a time, as
    :func:`read_reference` does, which this reader agrees with bit for bit. A log
    read with :func:`reader` has the series already: those entries it kept (asking it
    for others is a ``ValueError``)."""
    cached = log.cache.get(_KEY)
    if isinstance(cached, Reader):
        kept = cached.keys
        if (
            kept is not None
            and keys is not kept
            and not (isinstance(keys, set) and all(selected(kept, k) for k in keys))
        ):
            raise ValueError(
                f"{TOPIC} was read as the log was read, keeping some of its entries only"
                " (read_log's readers): read the log without them for every entry"
            )
        series = cached.series
        if keys is None or keys is kept:
            return series
        values = {k: v for k, v in series.values.items() if selected(keys, k)}
        return ControllerSeries(series.t_ns, series.phase, series.controller, values)
    whole = Reader(log, keys)
    whole.feed(log.packed(TOPIC))
    return whole.result()


def reader(keys: Keys = None) -> Callable[[SessionLog], Reader]:
    """What :func:`~exo_hil.log.file.read_log` streams ``/controller`` through,
    keeping the entries ``keys`` selects (None: every one)."""
    return lambda log: Reader(log, keys)


#: where the streamed series is kept in ``log.cache``
_KEY = "controller series"


class Reader:
    """:func:`read`, batch by batch (a :class:`~exo_hil.log.file.TopicReader`)."""

    def __init__(self, log: SessionLog, keys: Keys = None) -> None:
        self.log, self.keys = log, keys
        self.series = ControllerSeries(np.zeros(0, dtype=np.int64), [], [], {})
        self.times: list[NDArray[np.int64]] = []
        self.phase: list[str] = []
        self.controller: list[str] = []
        #: per batch with a message: its entries (those every message of it has once)
        self.values: list[dict[str, NDArray[np.float64]]] = []

    def feed(self, messages: Packed) -> None:
        """Decode one batch of ``/controller`` messages."""
        cls = message_class(SCHEMA_NAME, schema_data())
        grouping, alone, kept = skeleton.decode(
            self.log, TOPIC, messages, cls, lambda data: _Skeleton.of(data, cls), _texts_and_entries
        )
        if not len(kept):
            return
        where = grouping.which[kept]
        sks = grouping.skeletons
        for row, s in zip(kept.tolist(), where.tolist(), strict=True):
            phase, law = (sks[s].phase, sks[s].law) if s >= 0 else alone[row][:2]
            self.phase.append(phase)
            self.controller.append(law)
        self.values.append(_columns(kept, where, sks, grouping.matrices, alone, self.keys))
        self.times.append(messages.t_ns[kept].astype(np.int64))

    def result(self) -> ControllerSeries:
        """The series of every batch fed: an entry is a column if every batch has it,
        with the same number of values (the rule of :func:`_columns`, over the log)."""
        times = np.concatenate(self.times) if self.times else np.zeros(0, dtype=np.int64)
        values: dict[str, NDArray[np.float64]] = {}
        if self.values:
            first, *rest = self.values
            for name, col in first.items():
                parts = [col] + [v.get(name) for v in rest]
                if all(p is not None and p.shape[1] == col.shape[1] for p in parts):
                    values[name] = np.concatenate(parts) if rest else col  # type: ignore[arg-type]
        return ControllerSeries(times, self.phase, self.controller, values)

    def finish(self) -> None:
        """Keep the series (and what it kept) for :func:`read`."""
        self.series = self.result()
        self.values, self.times = [], []
        self.log.cache[_KEY] = self


def _texts_and_entries(m: Any) -> tuple[str, str, dict[str, list[list[float]]]]:
    """A decoded message's phase, control law and numeric entries (by name, each
    occurrence's values)."""
    entries: dict[str, list[list[float]]] = {}
    for e in m.info:
        if e.values:
            entries.setdefault(e.name, []).append(list(e.values))
    return m.phase, m.controller, entries


def _columns(
    kept: NDArray[np.int64],
    where: NDArray[np.int64],
    skeletons: list[_Skeleton],
    matrices: list[NDArray[np.uint8]],
    alone: dict[int, tuple[str, str, dict[str, list[list[float]]]]],
    keys: Keys,
) -> dict[str, NDArray[np.float64]]:
    """The numeric entries that every message has exactly once, with the same number
    of values (the rule of :func:`read_reference`), as (messages, values) arrays."""
    # every skeleton has at least one message (its own), so each group is one or more
    groups = [{k: [c for _, c in v] for k, v in sk.spans.items()} for sk in skeletons]
    groups += [{k: [len(x) for x in v] for k, v in e.items()} for _, _, e in alone.values()]
    out: dict[str, NDArray[np.float64]] = {}
    for name in sorted(set().union(*groups)) if groups else []:
        found = [g.get(name, []) for g in groups]
        if not selected(keys, name) or any(len(f) != 1 for f in found):
            continue
        count = found[0][0]
        if any(f[0] != count for f in found):
            continue
        col = np.empty((len(kept), count), dtype=np.float64)
        for s, matrix in enumerate(matrices):
            start = skeletons[s].spans[name][0][0]
            part = np.ascontiguousarray(matrix[:, start : start + 8 * count])
            col[where == s] = part.view("<f8").reshape(-1, count)
        for j in np.flatnonzero(where < 0).tolist():
            col[j] = alone[int(kept[j])][2][name][0]
        out[name] = col
    return out


@dataclass
class _Skeleton(skeleton.Skeleton):
    """One layout: its texts, and where each info entry's numbers start and how
    many there are."""

    phase: str
    law: str
    spans: dict[str, list[tuple[int, int]]]

    @classmethod
    def of(cls, data: bytes, message: Any) -> _Skeleton | None:
        """The skeleton of ``data``; None if protobuf does not decode it, it is not
        laid out as :class:`ControllerEncoder` writes (each field once, the values
        packed), or the walk does not find the numbers protobuf found."""
        try:
            m = message.FromString(data)
        except Exception:  # the runtime's DecodeError
            return None
        care = skeleton.care_for(data)
        spans: dict[str, list[tuple[int, int]]] = {}
        try:
            found = skeleton.fields(data, 0, len(data))
            top = skeleton.once([f for f in found if f[0] != 5], _TOP)
            if top is None:
                return None
            for number in (1, 4):  # the cycle and the solve time
                if number in top:
                    care[top[number][2] : top[number][3]] = skeleton.FREE
            for number, kind, start, end in found:
                if number != 5:
                    continue
                if kind != wire.LEN:
                    return None
                entry = skeleton.once(skeleton.fields(data, start, end), _ENTRY)
                if entry is None:
                    return None
                if 2 in entry and entry[2][3] > entry[2][2]:
                    a, b = entry[2][2], entry[2][3]
                    if (b - a) % 8:
                        return None
                    name = data[entry[1][2] : entry[1][3]].decode() if 1 in entry else ""
                    care[a:b] = skeleton.FREE
                    spans.setdefault(name, []).append((a, (b - a) // 8))
        except (skeleton.Malformed, UnicodeDecodeError):
            return None
        got: dict[str, list[bytes]] = {}
        for e in m.info:
            if e.values:
                got.setdefault(e.name, []).append(np.array(e.values, "<f8").tobytes())
        mine = {k: [data[a : a + 8 * c] for a, c in v] for k, v in spans.items()}
        return cls(care, m.phase, m.controller, spans) if got == mine else None


#: the wire types of ``Controller``'s fields but ``info``, and of ``ControllerInfo``'s
_TOP = {1: wire.I64, 2: wire.LEN, 3: wire.LEN, 4: wire.I64}
_ENTRY = {1: wire.LEN, 2: wire.LEN, 3: wire.LEN}


def read_reference(log: SessionLog, keys: Keys = None) -> ControllerSeries:
    """:func:`read`, one message at a time through the protobuf runtime: the reference
    the columnar reader is tested against."""
    cls = message_class(SCHEMA_NAME, schema_data())
    times: list[int] = []
    phases: list[str] = []
    laws: list[str] = []
    columns: dict[str, list[list[float]]] = {}
    lengths: dict[str, int] = {}
    for t_ns, m in log.decoded(TOPIC, cls):
        row = len(times)
        times.append(t_ns)
        phases.append(m.phase)
        laws.append(m.controller)
        for e in m.info:
            if not selected(keys, e.name) or not e.values:
                continue
            col = columns.setdefault(e.name, [])
            if len(col) != row or lengths.setdefault(e.name, len(e.values)) != len(e.values):
                lengths[e.name] = -1  # missing in some message, or of changing length
                continue
            col.append(list(e.values))
    values = {
        k: np.array(col, dtype=float)
        for k, col in columns.items()
        if lengths.get(k, -1) > 0 and len(col) == len(times)
    }
    return ControllerSeries(np.array(times, dtype=np.int64), phases, laws, values)
