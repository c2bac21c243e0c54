r"""Worst-case CAN / CAN FD frame times and the utilization of a cyclic schedule.

Classic CAN (Davis, Burns, Bril, Lukkien, *Controller Area Network (CAN)
schedulability analysis: refuted, revisited and revised*, Real-Time Systems 35,
2007, eq. (3))::

    C = g + 8 n + 13 + floor((g + 8 n - 1) / 4)      g = 34 (11-bit id) or 54 (29-bit)

``g`` counts the bits subject to stuffing besides the data (SOF, id, RTR/SRR, IDE,
r0/r1, DLC, 15-bit CRC), ``13`` the unstuffed tail (CRC delimiter 1, ACK 2, EOF 7
*and the 3-bit interframe space*), ``floor((g + 8n - 1)/4)`` the worst-case stuff
bits (one after the first 5 equal bits, then one per 4). So C already contains the
IFS: 135 bits for 8 bytes with an 11-bit id (55 + 10 n), 160 with a 29-bit id
(80 + 10 n). Do not add the IFS a second time when summing a schedule.

CAN FD (ISO 11898-1:2015), derived the same way, with two bit rates:

- Arbitration phase, nominal bit rate: SOF, id, RRS, IDE, FDF, res, BRS:
  ``A = 17`` bits (11-bit id) or ``A = 36`` (29-bit: SOF, 11 id, SRR, IDE, 18 id,
  RRS, FDF, res, BRS). The bit rate switches at the sample point of BRS, so BRS
  is counted at the nominal rate.
- Data phase, data bit rate: ESI, DLC (4) and the data: ``D = 5 + 8 n`` bits.
- Dynamic stuffing runs from SOF to the end of the data field: at most
  ``S = floor((A + D - 1) / 4)`` stuff bits in all, of which at most
  ``S_a = floor((A - 1) / 4)`` fall in the arbitration phase (4 for 11-bit ids).
  The bound charges ``S_a`` at the slow nominal rate and the rest,
  ``S - S_a``, at the data rate (the worst split).
- CRC field, data rate, no dynamic stuffing: stuff count (3 bits Gray + parity =
  4) and the CRC (17 bits for n <= 16, 21 above), with a fixed stuff bit before
  the stuff count and after every 4 bits: ``F = ceil((4 + crc) / 4)`` = 6 or 7.
  Then the CRC delimiter (1); the rate switches back at its sample point.
- Tail, nominal rate: ACK slot, ACK delimiter, EOF (7) and IFS (3): 12 bits.

Hence, with ``crc = 17 if n <= 16 else 21``::

    nominal_bits = A + floor((A - 1) / 4) + 12
    data_bits    = D + floor((A + D - 1) / 4) - floor((A - 1) / 4) + (4 + crc)
                   + ceil((4 + crc) / 4) + 1
    C_FD         = nominal_bits / f_nominal + data_bits / f_data

Worked case, 8 bytes, 11-bit id: nominal = 17 + 4 + 12 = 33; data = 69 + (21 - 4)
+ 21 + 6 + 1 = 114; at 1 / 5 Mbit/s: 33 µs + 22.8 µs = 55.8 µs. Without bit rate
switching (BRS = 0) all ``nominal_bits + data_bits`` run at the nominal rate.
Like Davis's C, the FD bits include the IFS.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from typing import Any

from exo_hil.can.errors import BusLoadError
from exo_hil.errors import UsageError

__all__ = [
    "BusLoadReport",
    "MessageLoad",
    "analyze_schedule",
    "classic_frame_bits",
    "fd_frame_bits",
    "frame_bits",
    "frame_time_s",
    "message_time_s",
]


def classic_frame_bits(n_bytes: int, *, extended: bool = False) -> int:
    """Worst-case bits of a classic CAN data frame of ``n_bytes`` (0..8), IFS included."""
    if not 0 <= n_bytes <= 8:
        raise UsageError(f"classic CAN payload: expected 0..8 bytes, got {n_bytes}")
    g = 54 if extended else 34
    return g + 8 * n_bytes + 13 + (g + 8 * n_bytes - 1) // 4


def fd_frame_bits(n_bytes: int, *, extended: bool = False) -> tuple[int, int]:
    """Worst-case (nominal-rate bits, data-rate bits) of a CAN FD frame, IFS included."""
    if not 0 <= n_bytes <= 64:
        raise UsageError(f"CAN FD payload: expected 0..64 bytes, got {n_bytes}")
    a = 36 if extended else 17
    d = 5 + 8 * n_bytes
    stuff_arb = (a - 1) // 4
    stuff_all = (a + d - 1) // 4
    crc_field = 4 + (17 if n_bytes <= 16 else 21)
    fixed = math.ceil(crc_field / 4)
    nominal = a + stuff_arb + 12
    data = d + (stuff_all - stuff_arb) + crc_field + fixed + 1
    return nominal, data


def frame_bits(
    n_bytes: int, *, fd: bool, extended: bool = False, brs: bool = True
) -> tuple[int, int]:
    """(nominal-rate bits, data-rate bits); classic frames and FD without BRS are all nominal."""
    if not fd:
        return classic_frame_bits(n_bytes, extended=extended), 0
    nominal, data = fd_frame_bits(n_bytes, extended=extended)
    return (nominal, data) if brs else (nominal + data, 0)


def frame_time_s(
    n_bytes: int,
    *,
    fd: bool,
    bitrate: float = 1_000_000,
    data_bitrate: float = 5_000_000,
    extended: bool = False,
    brs: bool = True,
) -> float:
    """Worst-case transmission time of one frame in seconds (IFS included)."""
    nominal, data = frame_bits(n_bytes, fd=fd, extended=extended, brs=brs)
    return nominal / bitrate + data / data_bitrate


def message_time_s(
    frame: Any, bitrate: float = 1_000_000, data_bitrate: float = 5_000_000
) -> float:
    """Worst-case time of a ``can.Message`` on the wire."""
    return frame_time_s(
        len(frame.data),
        fd=bool(frame.is_fd),
        bitrate=bitrate,
        data_bitrate=data_bitrate,
        extended=bool(frame.is_extended_id),
        brs=bool(frame.bitrate_switch),
    )


@dataclass(frozen=True, slots=True)
class MessageLoad:
    """One message of a schedule: its worst-case time and its share of the bus."""

    name: str
    frame_id: int
    n_bytes: int
    is_fd: bool
    frames_per_s: float
    nominal_bits: int
    data_bits: int
    frame_time_us: float
    utilization: float  #: fraction of the bus, 0..1


@dataclass(frozen=True, slots=True)
class BusLoadReport:
    """Utilization of a cyclic schedule against a budget."""

    profile: str
    is_fd: bool
    bitrate: int
    data_bitrate: int
    rate_hz: float
    node_ids: tuple[int, ...]
    budget: float
    messages: tuple[MessageLoad, ...] = field(default_factory=tuple)

    @property
    def total(self) -> float:
        """Total utilization (fraction of the bus)."""
        return sum(m.utilization for m in self.messages)

    @property
    def within_budget(self) -> bool:
        return self.total <= self.budget

    def check(self) -> None:
        """Raise :class:`BusLoadError` (exit code 3) when over budget."""
        if not self.within_budget:
            raise BusLoadError(
                f"bus load {100 * self.total:.1f} % exceeds the budget of "
                f"{100 * self.budget:.1f} % ({self.profile}, {len(self.node_ids)} joints at "
                f"{self.rate_hz:g} Hz, {self.bitrate / 1e6:g} Mbit/s"
                + (f" / {self.data_bitrate / 1e6:g} Mbit/s data)" if self.is_fd else ")")
            )

    def as_dict(self) -> dict[str, Any]:
        out = asdict(self)
        out["total"] = self.total
        out["within_budget"] = self.within_budget
        return out

    def table(self) -> str:
        """A plain-text table, one line per message, then the total."""
        rate = f"{self.bitrate / 1e6:g} Mbit/s"
        if self.is_fd:
            rate += f" / {self.data_bitrate / 1e6:g} Mbit/s data"
        lines = [
            f"{self.profile}: {len(self.node_ids)} joints {list(self.node_ids)} at "
            f"{self.rate_hz:g} Hz, {rate}",
            f"{'message':<24}{'id':>6}{'bytes':>6}{'frames/s':>10}{'bits n+d':>10}"
            f"{'time us':>9}{'load %':>8}",
        ]
        for m in self.messages:
            lines.append(
                f"{m.name:<24}{m.frame_id:>#6x}{m.n_bytes:>6}{m.frames_per_s:>10g}"
                f"{f'{m.nominal_bits}+{m.data_bits}':>10}{m.frame_time_us:>9.1f}"
                f"{100 * m.utilization:>8.2f}"
            )
        verdict = "within" if self.within_budget else "OVER"
        lines.append(
            f"total {100 * self.total:.1f} % of the bus, budget {100 * self.budget:.1f} %: "
            f"{verdict} budget"
        )
        return "\n".join(lines)


def analyze_schedule(
    codec: Any,
    node_ids: Sequence[int],
    rate_hz: float,
    *,
    bitrate: int = 1_000_000,
    data_bitrate: int = 5_000_000,
    budget: float = 0.70,
) -> BusLoadReport:
    """Utilization of one cycle per ``1/rate_hz``: SYNC, the torque command frame(s)
    carrying ``node_ids``, one DriveStatus per node, plus each node's Heartbeat at
    its DBC ``GenMsgCycleTime``. ``codec`` is an :class:`exo_hil.can.codec.Codec`.
    """
    nodes = tuple(node_ids)
    if not nodes:
        raise UsageError("bus load: expected at least one joint, got none")
    if rate_hz <= 0 or not math.isfinite(rate_hz):
        raise UsageError(f"bus load: expected a rate > 0 Hz, got {rate_hz}")
    if not 0 < budget <= 1:
        raise UsageError(f"bus load: expected a budget in (0, 1], got {budget}")
    if bitrate <= 0 or data_bitrate <= 0:
        raise UsageError(f"bus load: expected positive bit rates, got {bitrate}, {data_bitrate}")
    db = codec.database
    entries: list[tuple[Any, float]] = []

    def msg(fid: int) -> Any:
        return db.get_message_by_frame_id(fid)

    entries.append((msg(codec.frame_id("Sync")), rate_hz))
    for fid in sorted({codec.frame_id("TorqueCommand", n) for n in nodes}):
        entries.append((msg(fid), rate_hz))
    for n in nodes:
        entries.append((msg(codec.frame_id("DriveStatus", n)), rate_hz))
    for n in nodes:
        hb = msg(codec.frame_id("Heartbeat", n))
        entries.append((hb, 1000.0 / hb.cycle_time if hb.cycle_time else 10.0))
    loads = []
    for m, fps in entries:
        brs = bool(m.is_fd)
        nominal, data = frame_bits(m.length, fd=bool(m.is_fd), brs=brs)
        t = nominal / bitrate + data / data_bitrate
        loads.append(
            MessageLoad(
                m.name, m.frame_id, m.length, bool(m.is_fd), fps, nominal, data, 1e6 * t, fps * t
            )
        )
    return BusLoadReport(
        profile=getattr(codec, "source", "") or ("CAN FD" if codec.is_fd else "classic CAN"),
        is_fd=bool(codec.is_fd),
        bitrate=int(bitrate),
        data_bitrate=int(data_bitrate),
        rate_hz=float(rate_hz),
        node_ids=nodes,
        budget=float(budget),
        messages=tuple(loads),
    )
