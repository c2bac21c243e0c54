"""A lint for exo-hil DBC databases (run by the tests and ``exo-hil busload --lint``).

Checks, each with a code:

=====  ==================================================================
E001   frame ids unique
E002   11-bit ids only (no extended frames, id <= 0x7FF)
E003   payload size valid for the frame format (classic 0..8; FD 0..8, 12,
       16, 20, 24, 32, 48, 64) and every signal inside the payload
E004   no two signals of a message share a bit
E005   every signal of a command message (sent by ``Master``) has a range
       (cantools reads ``[0|0]`` as "no range")
E006   E2E header present: ``CRC`` at bit 0 (16 bits on FD, 8 on classic)
       and ``Counter`` (8 bits on FD, 4 on classic)
E007   all messages of a database use the same frame format
E008   a signal's declared range fits its bits at its scale and offset (a
       range the raw value cannot reach is a value that cannot be sent)
W001   a cyclic message (Sync, TorqueCommand, DriveStatus, Heartbeat)
       without ``GenMsgCycleTime``
W002   a signal of a non-command message without a range
=====  ==================================================================
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from exo_hil.errors import DbcError

__all__ = [
    "FD_PAYLOAD_SIZES",
    "LintIssue",
    "format_issues",
    "lint",
    "lint_errors",
    "representable_range",
    "require_clean",
]

FD_PAYLOAD_SIZES = frozenset((*range(9), 12, 16, 20, 24, 32, 48, 64))
_CYCLIC = ("Sync", "TorqueCommand", "DriveStatus", "Heartbeat")


@dataclass(frozen=True, slots=True)
class LintIssue:
    """One finding: ``code`` (E… error, W… warning), where, and what."""

    code: str
    message: str  #: DBC message name ("" for the database)
    signal: str  #: signal name ("" for the message)
    text: str

    @property
    def is_error(self) -> bool:
        return self.code.startswith("E")

    def __str__(self) -> str:
        where = ".".join(p for p in (self.message, self.signal) if p) or "database"
        return f"{self.code} {where}: {self.text}"


def _bits(sig: Any) -> set[int]:
    """Bit positions (byte * 8 + bit, LSB = 0) a signal occupies."""
    if sig.byte_order == "little_endian":
        return set(range(sig.start, sig.start + sig.length))
    out: set[int] = set()
    pos = sig.start
    for _ in range(sig.length):  # Motorola: walk from MSB down, wrapping bytes
        out.add(pos)
        pos = pos - 1 if pos % 8 else pos + 15
    return out


def representable_range(sig: Any) -> tuple[float, float] | None:
    """The physical values an integer signal's raw bits can carry (None for floats)."""
    if sig.is_float:
        return None
    if sig.is_signed:
        raw = (-(2 ** (sig.length - 1)), 2 ** (sig.length - 1) - 1)
    else:
        raw = (0, 2**sig.length - 1)
    ends = sorted(r * sig.scale + sig.offset for r in raw)
    return ends[0], ends[1]


def lint(database: Any) -> list[LintIssue]:
    """Check a ``cantools.database.can.Database``; an empty list means clean."""
    issues: list[LintIssue] = []

    def add(code: str, msg: str, sig: str, text: str) -> None:
        issues.append(LintIssue(code, msg, sig, text))

    seen: dict[int, str] = {}
    formats = {bool(m.is_fd) for m in database.messages}
    if len(formats) > 1:
        add("E007", "", "", "mixes CAN FD and classic messages")
    for m in database.messages:
        if m.frame_id in seen:
            add("E001", m.name, "", f"frame id 0x{m.frame_id:X} already used by {seen[m.frame_id]}")
        seen.setdefault(m.frame_id, m.name)
        if m.is_extended_frame or m.frame_id > 0x7FF:
            add("E002", m.name, "", f"expected an 11-bit id, got 0x{m.frame_id:X}")
        valid = FD_PAYLOAD_SIZES if m.is_fd else frozenset(range(9))
        if m.length not in valid:
            kind = "CAN FD" if m.is_fd else "classic CAN"
            add("E003", m.name, "", f"payload of {m.length} bytes is not a valid {kind} size")
        used: dict[int, str] = {}
        for s in m.signals:
            bits = _bits(s)
            if max(bits) >= 8 * m.length or min(bits) < 0:
                add("E003", m.name, s.name, f"extends beyond the {m.length}-byte payload")
            clash = sorted({used[b] for b in bits if b in used})
            if clash:
                add("E004", m.name, s.name, f"overlaps signal(s) {', '.join(clash)}")
            for b in bits:
                used.setdefault(b, s.name)
            if s.name in ("CRC", "Counter"):
                continue
            reach = representable_range(s)
            if reach is not None and s.minimum is not None and s.maximum is not None:
                lo, hi = reach
                slack = abs(s.scale) * 1e-6
                if s.minimum < lo - slack or s.maximum > hi + slack:
                    add(
                        "E008",
                        m.name,
                        s.name,
                        f"range [{s.minimum:g}|{s.maximum:g}] does not fit"
                        f" {s.length} {'signed' if s.is_signed else 'unsigned'} bits at scale"
                        f" {s.scale:g}, offset {s.offset:g} (they carry [{lo:g}|{hi:g}])",
                    )
            if s.minimum is None or s.maximum is None:
                if "Master" in (m.senders or []):
                    add("E005", m.name, s.name, "command signal without a range ([0|0])")
                else:
                    add("W002", m.name, s.name, "signal without a range ([0|0])")
        names = {s.name: s for s in m.signals}
        crc_len, ctr_len = (16, 8) if m.is_fd else (8, 4)
        crc = names.get("CRC")
        if crc is None or crc.start != 0 or crc.length != crc_len:
            add("E006", m.name, "CRC", f"expected an E2E CRC of {crc_len} bits at bit 0")
        ctr = names.get("Counter")
        if ctr is None or ctr.length != ctr_len:
            add("E006", m.name, "Counter", f"expected an E2E alive counter of {ctr_len} bits")
        if m.name.split("_")[0] in _CYCLIC and not m.cycle_time:
            add("W001", m.name, "", "cyclic message without GenMsgCycleTime")
    return issues


def lint_errors(issues: list[LintIssue], source: str) -> DbcError | None:
    """The error to raise for the E… issues of DBC ``source`` (None if there are none)."""
    errors = [i for i in issues if i.is_error]
    if not errors:
        return None
    return DbcError(f"DBC {source} fails the lint: {errors[0]} ({len(errors)} error(s))")


def require_clean(database: Any, source: str) -> None:
    """Raise :class:`DbcError` if ``database`` has a lint error (warnings pass)."""
    err = lint_errors(lint(database), source)
    if err is not None:
        raise err


def format_issues(issues: list[LintIssue]) -> str:
    """One line per issue."""
    return "\n".join(str(i) for i in issues)
