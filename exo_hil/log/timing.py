"""``/timing``: ``exo_hil.Timing`` (``timing.proto``), one message per control cycle."""

from __future__ import annotations

import struct
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from exo_hil.log import skeleton, wire
from exo_hil.log.file import SessionLog
from exo_hil.log.schema import message_class, project_schema

TOPIC = "/timing"
SCHEMA_NAME = "exo_hil.Timing"


def schema_data() -> bytes:
    """The FileDescriptorSet of ``timing.proto``."""
    return project_schema("timing")


#: cycle (fixed64, 1), cycle time (double, 3), jitter (double, 4), overruns (fixed64, 5),
#: the parts: read, control, slot, log (double, 6-9), the processor time (double, 10)
_FIXED = struct.Struct("<BQBdBdBQBdBdBdBdBd")

#: where a cycle's time went (``/timing``'s read_s, control_s, slot_s, log_s) [s]
PARTS = ("read", "control", "slot", "log")

#: each part in a sentence ("… 34.0 ms of it in reading the drives' statuses")
PART_PHRASES = {
    "read": "in reading the drives' statuses",
    "control": "in the control law and its command",
    "slot": "waiting for the next slot",
    "log": "logging",
}

#: each part's colour, the same in the Foxglove layout and in ``exo-hil report``
PART_COLOURS = {"read": "#1f77b4", "control": "#ff7f0e", "slot": "#2ca02c", "log": "#9467bd"}

#: a cycle's :data:`PARTS` [s], and those of a record that has none
Parts = tuple[float, float, float, float]
NO_PARTS: Parts = (0.0, 0.0, 0.0, 0.0)


class TimingEncoder:
    """Serialises ``exo_hil.Timing``: its fixed-width fields in one ``struct.pack``,
    then the phase (encoded once per phase name)."""

    def __init__(self) -> None:
        self._phases: dict[str, bytes] = {}

    def encode(
        self,
        cycle: int,
        phase: str,
        cycle_time_s: float,
        jitter_s: float,
        overruns: int,
        parts: Parts = NO_PARTS,
        cpu_s: float = 0.0,
    ) -> bytes:
        """One message; ``parts`` are the cycle's :data:`PARTS`, ``cpu_s`` the thread's
        processor time since the last message (realtime; 0: not measured) [s]."""
        tail = self._phases.get(phase)
        if tail is None:
            tail = self._phases[phase] = wire.string_field(2, phase)
        read, control, slot, logged = parts
        fixed = _FIXED.pack(
            0x09, cycle, 0x19, cycle_time_s, 0x21, jitter_s, 0x29, overruns,
            0x31, read, 0x39, control, 0x41, slot, 0x49, logged, 0x51, cpu_s,
        )  # fmt: skip
        return fixed + tail


@dataclass
class TimingSeries:
    """The ``/timing`` messages as arrays."""

    t_ns: NDArray[np.int64]
    cycle: NDArray[np.int64]
    phase: list[str]
    cycle_time_s: NDArray[np.float64]
    jitter_s: NDArray[np.float64]
    overruns: NDArray[np.int64]
    #: where each cycle's time went (:data:`PARTS`; 0 in logs from before them) [s]
    read_s: NDArray[np.float64]
    control_s: NDArray[np.float64]
    slot_s: NDArray[np.float64]
    log_s: NDArray[np.float64]
    #: realtime: the thread's processor time since the previous message (0: lockstep) [s]
    cpu_s: NDArray[np.float64]


def read(log: SessionLog) -> TimingSeries:
    """Every ``/timing`` message (damaged ones counted in ``log.undecodable``).

    Columnar (:mod:`exo_hil.log.skeleton`): the messages of one phase are the same
    bytes but for their fixed-width numbers, so each field is one slice of its
    layout's byte matrix; what no skeleton takes is parsed one message at a time, as
    :func:`read_reference` does, which this agrees with bit for bit."""
    messages = log.packed(TOPIC)
    cls = message_class(SCHEMA_NAME, schema_data())
    grouping, alone, kept = skeleton.decode(
        log, TOPIC, messages, cls, lambda data: _Timing.of(data, cls), _phase_and_values
    )
    where = grouping.which[kept]
    sks = grouping.skeletons
    bits = np.zeros((len(kept), len(_NUMBERS)), dtype="<u8")  # each field's 8 bytes
    for s, (sk, matrix) in enumerate(zip(sks, grouping.matrices, strict=True)):
        bits[where == s] = skeleton.fixed64(matrix, sk.at)
    phase = [sks[s].phase if s >= 0 else "" for s in where.tolist()]
    for j in np.flatnonzero(where < 0).tolist():
        phase[j], row = alone[int(kept[j])]
        bits[j] = row
    ints, floats = bits.view(np.int64), bits.view("<f8")
    return TimingSeries(
        t_ns=messages.t_ns[kept].astype(np.int64),
        cycle=ints[:, 0].copy(),
        phase=phase,
        cycle_time_s=floats[:, 1].copy(),
        jitter_s=floats[:, 2].copy(),
        overruns=ints[:, 3].copy(),
        read_s=floats[:, 4].copy(),
        control_s=floats[:, 5].copy(),
        slot_s=floats[:, 6].copy(),
        log_s=floats[:, 7].copy(),
        cpu_s=floats[:, 8].copy(),
    )


#: the numeric fields of ``Timing``, in :class:`TimingSeries`' order (all 8 bytes:
#: fixed64 or double)
_NUMBERS = (1, 3, 4, 5, 6, 7, 8, 9, 10)
_FIELDS = {2: wire.LEN, **dict.fromkeys(_NUMBERS, wire.I64)}


def _phase_and_values(m: Any) -> tuple[str, list[int]]:
    """A decoded message's phase and the 8 bytes of each number (as an unsigned int)."""
    row = []
    for name in _NAMES:
        value = getattr(m, name)
        row.append(value if isinstance(value, int) else _BITS.unpack(struct.pack("<d", value))[0])
    return m.phase, row


_NAMES = (
    *("cycle", "cycle_time_s", "jitter_s", "overruns", "read_s"),
    *("control_s", "slot_s", "log_s", "cpu_s"),
)
_BITS = struct.Struct("<Q")


@dataclass
class _Timing(skeleton.Skeleton):
    """One layout of ``Timing``: its phase, and the offset of each number (-1: absent,
    protobuf's 0)."""

    phase: str
    at: NDArray[np.int64]

    @classmethod
    def of(cls, data: bytes, message: Any) -> _Timing | None:
        """The layout of ``data``; None if protobuf does not decode it, a field is
        there twice or of another wire type, or the walk does not find the numbers
        protobuf found."""
        try:
            m = message.FromString(data)
        except Exception:  # the runtime's DecodeError
            return None
        care = skeleton.care_for(data)
        try:
            found = skeleton.once(skeleton.fields(data, 0, len(data)), _FIELDS)
            if found is None:
                return None
            phase = data[found[2][2] : found[2][3]].decode() if 2 in found else ""
        except (skeleton.Malformed, UnicodeDecodeError):
            return None
        at = []
        for number in _NUMBERS:
            f = found.get(number)
            at.append(f[2] if f else -1)
            if f:
                care[f[2] : f[3]] = skeleton.FREE
        mine = [_BITS.unpack_from(data, a)[0] if a >= 0 else 0 for a in at]
        if phase != m.phase or mine != _phase_and_values(m)[1]:
            return None
        return cls(care, phase, np.array(at, dtype=np.int64))


def read_reference(log: SessionLog) -> TimingSeries:
    """:func:`read`, one message at a time through the protobuf runtime: the reference
    the columnar reader is tested against."""
    cls = message_class(SCHEMA_NAME, schema_data())
    blocks: list[list[NDArray[Any]]] = []
    phase: list[str] = []
    rows: list[tuple[int, ...]] = []

    def close_block() -> None:  # a block's rows as arrays: no tuple per message held
        cols = list(zip(*rows, strict=True))
        blocks.append([np.array(c, dtype=d) for c, d in zip(cols, _DTYPES, strict=True)])
        rows.clear()

    for t_ns, m in log.decoded(TOPIC, cls):
        phase.append(m.phase)
        row = (t_ns, m.cycle, m.cycle_time_s, m.jitter_s, m.overruns, m.read_s, m.control_s)
        rows.append((*row, m.slot_s, m.log_s, m.cpu_s))
        if len(rows) == _BLOCK:
            close_block()
    if rows:
        close_block()
    if not blocks:
        blocks.append([np.zeros(0, dtype=d) for d in _DTYPES])
    c = [np.concatenate(parts) for parts in zip(*blocks, strict=True)]
    c[0], c[1], c[4] = (c[k].view(np.int64) for k in (0, 1, 4))
    return TimingSeries(
        t_ns=c[0],
        cycle=c[1],
        phase=phase,
        cycle_time_s=c[2],
        jitter_s=c[3],
        overruns=c[4],
        read_s=c[5],
        control_s=c[6],
        slot_s=c[7],
        log_s=c[8],
        cpu_s=c[9],
    )


#: messages decoded to a block of arrays at a time
_BLOCK = 1 << 14
#: the log time, the cycle and the overruns are unsigned on the wire: read as they are
#: and seen as int64 (past 2**63 - 1 they wrap, as in the columnar reader)
_DTYPES = (np.uint64, np.uint64, float, float, np.uint64, float, float, float, float, float)


def processor_share(
    cycle_s: NDArray[np.float64], cpu_s: NDArray[np.float64], window_s: float = 1.0
) -> tuple[float, float]:
    """The loop's time on the processor as a share of its wall time, over all the
    cycles and at most in a window of ``window_s`` of wall time (the windows follow
    one another from the first cycle; the last, partial one counts when it is the
    only one). SCHED_FIFO loops are stopped by the kernel over its realtime share of
    a second (``exo_hil.can.vbus.spin``), so the peak is the figure to hold under it.
    (0, 0) without cycles."""
    wall = float(np.sum(cycle_s))
    if len(cycle_s) == 0 or wall <= 0.0:
        return 0.0, 0.0
    overall = float(np.sum(cpu_s)) / wall
    start = np.cumsum(cycle_s) - cycle_s
    # (a nanosecond's grace: a sum of a thousand 1 ms cycles is 0.9999999999999 s)
    window = ((start + 1e-9) // window_s).astype(np.int64)
    full = int(window[-1])  # the windows before the last one are whole
    if full == 0:
        return overall, overall
    on = np.bincount(window, weights=cpu_s)[:full]
    of = np.bincount(window, weights=cycle_s)[:full]
    return overall, float(np.max(on / of))
