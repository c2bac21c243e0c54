"""The bus side of the virtual exoskeleton: frames in, their checks, sessions, rejects.

What the drives' communication firmware does before the drive firmware
(:mod:`firmware_sim.bank`) sees a message: decode through the shared codec, the E2E
checks (CRC, alive counter, DLC, ranges), the session's freshness and MAC
(:mod:`exo_hil.can.secoc`), the EStop frame that needs none of them, and which drives
a rejected frame counts against. The cycle (SYNC, physics, clocks) is
:mod:`firmware_sim.exoskeleton`'s, which builds on :class:`BusSide`.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable
from typing import cast

import can

from exo_hil.can.codec import Codec
from exo_hil.can.e2e import e2e_crc
from exo_hil.can.errors import (
    AuthError,
    CounterError,
    CrcError,
    DlcError,
    FrameFormatError,
    FreshnessError,
    MacError,
    NoSessionError,
    RangeError,
    RepeatedCounterError,
    ReservedBitsError,
    StaleCounterError,
    UnknownFrameError,
)
from exo_hil.can.messages import (
    DriveState,
    DriveStatus,
    EStop,
    Message,
    ParamRequest,
    SessionRequest,
    SessionResponse,
    SessionStart,
    SessionStatus,
    Sync,
    TorqueCommand,
)
from exo_hil.can.secoc import Verifier
from exo_hil.errors import FirmwareError, FrameError
from firmware_sim.defects import Defect
from firmware_sim.drive import ReferenceDrive, StatusWindow

_log = logging.getLogger(__name__)
_TRACE = 5  # below DEBUG: per-frame logging costs nothing when off

#: Reject reason per decoding error class (most specific first).
REJECT_REASONS: tuple[tuple[type[Exception], str], ...] = (
    (CrcError, "crc"),
    (MacError, "mac"),
    (FreshnessError, "freshness"),
    (NoSessionError, "no_session"),
    (ReservedBitsError, "reserved"),
    (RepeatedCounterError, "counter_repeated"),
    (StaleCounterError, "counter_stale"),
    (CounterError, "counter"),
    (DlcError, "dlc"),
    (RangeError, "range"),
    (FrameFormatError, "format"),
    (UnknownFrameError, "unknown_id"),
)


def reject_reason(err: Exception) -> str:
    """Short name of the check a frame failed (``crc``, ``counter_stale``, ``dlc`` …)."""
    for cls, name in REJECT_REASONS:
        if isinstance(err, cls):
            return name
    return "other"


def status_window(codec: Codec, node: int) -> StatusWindow:
    """The DriveStatus signal ranges of the DBC (position rolls over, the rest saturate)."""
    try:
        msg = codec.database.get_message_by_frame_id(codec.frame_id(DriveStatus, node))
        lo = msg.get_signal_by_name("Position").minimum
        hi = msg.get_signal_by_name("Position").maximum
        vel = msg.get_signal_by_name("Velocity").maximum
        tq = msg.get_signal_by_name("Torque").maximum
    except Exception as err:
        raise FirmwareError(f"DBC has no usable DriveStatus for node {node}: {err}") from err
    return StatusWindow(
        position_lo_rad=-math.inf if lo is None else float(lo),
        position_hi_rad=math.inf if hi is None else float(hi),
        velocity_max_rad_s=math.inf if vel is None else float(vel),
        torque_max_nm=math.inf if tq is None else float(tq),
    )


class BusSide:
    """Frames in, checked, to the drives; their answers out (the exoskeleton's bus side).

    The subclass sets :attr:`codec`, :attr:`drives`, :attr:`defects`, the drives' clock
    ``_t`` and the outgoing queue ``_tx`` and calls :meth:`_listen`; it owns the cycle
    (:meth:`_on_sync`).
    """

    codec: Codec
    drives: tuple[ReferenceDrive, ...]
    defects: Defect
    _t: float
    _tx: list[Message]

    def _listen(
        self,
        codec: Codec,
        key: bytes | None,
        nonce_source: Callable[[int], bytes] | None,
    ) -> None:
        """Set up the checks and the address book for :attr:`drives`."""
        self.frames_in = 0
        self.frames_out = 0
        self._by_node = {d.node: d for d in self.drives}
        self._estop_id = codec.frame_id(EStop)
        self._e2e_off = bool(self.defects & Defect.E2E_CHECK_OFF)
        self._mac_off = bool(self.defects & Defect.MAC_CHECK_OFF)
        self._guard = (
            Verifier(codec, key)
            if nonce_source is None
            else Verifier(codec, key, nonce_source=nonce_source)
        )
        #: reject counts since the last summary, and the reasons already reported
        self._reject_summary: dict[str, int] = {}
        self._monitor = codec.counter_monitor()
        self._is_fd = codec.is_fd
        # Which drives a rejected frame counts against.
        everyone = self.drives
        self._addressees: dict[int, tuple[ReferenceDrive, ...]] = {
            codec.frame_id(Sync): everyone,
            codec.frame_id(EStop): everyone,
        }
        for fid in codec.command_frame_ids:
            self._addressees[fid] = tuple(
                self._by_node[nd] for nd in codec.command_frame_nodes(fid) if nd in self._by_node
            )
        self._param_ids: set[int] = set()
        for d in self.drives:
            fid = codec.frame_id(ParamRequest, d.node)
            self._addressees[fid] = (d,)
            self._param_ids.add(fid)
        self._command_ids = set(codec.command_frame_ids)
        #: frames bound to a session (MAC'd on CAN FD): SYNC, commands, parameters
        self._session_ids = frozenset({codec.frame_id(Sync), *self._command_ids, *self._param_ids})
        self.foreign_rejects: dict[str, int] = {}

    def _on_sync(self, at: float) -> None:
        raise NotImplementedError  # the cycle: firmware_sim.exoskeleton

    def _encode(self) -> list[can.Message]:
        out: list[can.Message] = []
        enc = self.codec.encode
        tx = self._tx
        for m in tx:
            out += enc(m)
        tx.clear()
        self.frames_out += len(out)
        return out

    def _collect(self) -> None:
        tx = self._tx
        for d in self.drives:
            if d.outbox:
                tx += d.outbox
                d.outbox.clear()

    def _arrival(self, frame: can.Message) -> float:
        """The drives' time at which ``frame`` arrived: by default that of their last
        period (the time a frame is read at, in lockstep and with an injected clock)."""
        return self._t

    def _handle(self, frame: can.Message) -> None:
        self.frames_in += 1
        if frame.arbitration_id == self._estop_id and not frame.is_error_frame:
            self._on_estop_frame(frame)
            return
        try:
            msg = self.codec.decode(frame)
        except CrcError as err:
            if not self._e2e_off:
                self._reject(frame, err)
                return
            fixed = self._decode_ignoring_crc(frame)
            if fixed is None:
                return
            msg = fixed
        except FrameError as err:
            self._reject(frame, err)
            return
        typ = type(msg)
        guarded = self._guarded(frame)
        if guarded and not self._authentic(frame, msg.counter):
            return
        if typ is TorqueCommand:
            cmd = cast(TorqueCommand, msg)
            ctr = cmd.counter
            if not guarded:
                try:
                    self._monitor.check(frame.arbitration_id, ctr)
                except CounterError as err:
                    if not self._e2e_off:
                        self._reject(frame, err)
                        return
            now = self._arrival(frame)
            late = now > self._t  # arrived after the drives' last period began
            by_node = self._by_node
            members = self._guard.members if guarded else None
            for sp in cmd.setpoints:
                d = by_node.get(sp.node)
                if d is not None and (members is None or sp.node in members):
                    if late:
                        d.meet_watchdog(now)
                    d.on_command(sp, ctr, now)
        elif typ is Sync:
            self._on_sync(self._arrival(frame))
        elif typ is ParamRequest:
            assert isinstance(msg, ParamRequest)
            d = self._by_node.get(msg.node)
            if d is None:
                return
            if guarded:
                if msg.node in self._guard.members:
                    self._tx.append(d.on_param(msg))
            elif self._counter_ok(frame, msg.counter):
                self._tx.append(d.on_param(msg))
        elif typ is SessionRequest:
            self._on_session_request()
        elif typ is SessionStart:
            assert isinstance(msg, SessionStart)
            self._on_session_start(frame, msg)
        else:
            _log.log(_TRACE, "ignoring %s", msg)

    def _on_estop_frame(self, frame: can.Message) -> None:
        # Never authenticated, and honoured with any reason code (also unknown ones):
        # stopping must never need a key or a DBC update. Only a frame that fails its
        # CRC, length or format is not an e-stop.
        try:
            self.codec.check_frame(frame)
        except FrameError as err:
            self._reject(frame, err)
            return
        k = 2 if self._is_fd else 1
        _log.info(
            "EStop received (reason byte 0x%s): safe stop on every drive",
            bytes(frame.data[k:]).hex(),
        )
        for d in self.drives:
            d.on_estop(self._t)
        self._collect()

    # -- sessions (exo_hil.can.secoc) ---------------------------------------------------
    def _guarded(self, frame: can.Message) -> bool:
        """Whether ``frame`` goes through the session's freshness (and MAC) checks: every
        SYNC, command and parameter request once a key is set or a session started."""
        if frame.arbitration_id not in self._session_ids or self._mac_off:
            return False
        guard = self._guard
        return guard.enabled or bool(guard.members)

    def _authentic(self, frame: can.Message, counter: int) -> bool:
        try:
            self._guard.verify(frame, counter)
        except AuthError as err:
            self._reject(frame, err)
            return False
        return True

    def _on_session_request(self) -> None:
        digest = self.codec.protocol_digest
        fd = self._guard.enabled
        for d in self.drives:
            nonce = self._guard.challenge(d.node)
            self._tx.append(
                SessionResponse(
                    d.node,
                    SessionStatus.CHALLENGE,
                    digest,
                    nonce if fd else 0,
                    d.next_session_counter(),
                )
            )

    def _on_session_start(self, frame: can.Message, msg: SessionStart) -> None:
        d = self._by_node.get(msg.node)
        if d is None:
            return
        guard = self._guard
        challenge = guard.take_challenge(msg.node)
        if challenge is None:
            outcome = SessionStatus.REFUSED_NO_CHALLENGE
            self._reject(
                frame,
                FreshnessError(
                    f"SessionStart for drive {msg.node} without a challenge (a replay?)"
                ),
            )
        elif not guard.start_ok(frame, challenge) and not self._mac_off:
            outcome = SessionStatus.REFUSED_AUTH
            self._reject(
                frame, MacError(f"MAC of the SessionStart for drive {msg.node} does not verify")
            )
        elif msg.protocol_digest != self.codec.protocol_digest:
            outcome = SessionStatus.REFUSED_DIGEST
            _log.warning(
                "drive %d refused a session: the master's protocol digest 0x%08X is not "
                "the drives' 0x%08X (another DBC)",
                msg.node,
                msg.protocol_digest,
                self.codec.protocol_digest,
            )
        elif d.state not in (DriveState.DISABLED, DriveState.FAULT):
            outcome = SessionStatus.REFUSED_STATE
            _log.warning(
                "drive %d refused a new session while %s: its master keeps it",
                msg.node,
                d.state.name,
            )
        else:
            outcome = SessionStatus.ACCEPTED
            if guard.join(msg.node, msg.session_nonce):
                self._summarise_rejects()
                self._monitor.reset()
                _log.info("new session 0x%016X", msg.session_nonce)
            d.new_session()
        self._tx.append(
            SessionResponse(
                msg.node, outcome, self.codec.protocol_digest, 0, d.next_session_counter()
            )
        )

    def _summarise_rejects(self) -> None:
        counts = self._reject_summary
        if counts:
            text = ", ".join(f"{k} {v}" for k, v in sorted(counts.items()))
            _log.warning(
                "drives rejected %d frame(s) (since the last session start or boot): %s",
                sum(counts.values()),
                text,
            )
            counts.clear()

    def _decode_ignoring_crc(self, frame: can.Message) -> Message | None:
        # Defect e2e_check_off: re-seal the frame with a correct CRC and use it anyway.
        k = 2 if self._is_fd else 1
        data = bytes(frame.data)
        crc = e2e_crc(frame.arbitration_id, data[k:], fd=self._is_fd)
        fixed = can.Message(
            arbitration_id=frame.arbitration_id,
            data=crc.to_bytes(k, "little") + data[k:],
            is_extended_id=False,
            is_fd=frame.is_fd,
            bitrate_switch=frame.bitrate_switch,
        )
        try:
            return self.codec.decode(fixed)
        except FrameError as err2:
            self._reject(frame, err2)
            return None

    def _counter_ok(self, frame: can.Message, counter: int) -> bool:
        try:
            self._monitor.check(frame.arbitration_id, counter)
        except CounterError as err:
            if self._e2e_off:
                return True
            self._reject(frame, err)
            return False
        return True

    def _reject(self, frame: can.Message, err: Exception) -> None:
        reason = reject_reason(err)
        counts = self._reject_summary
        if reason not in counts:  # once per reason at the default verbosity, then counted
            _log.warning(
                "drives reject frame 0x%03X (%s): %s; further rejects are counted "
                "(REJECT_COUNT, summary at the next session start and at exit)",
                frame.arbitration_id,
                reason,
                err,
            )
        counts[reason] = counts.get(reason, 0) + 1
        _log.debug("frame 0x%03X rejected (%s): %s", frame.arbitration_id, reason, err)
        drives = self._addressees.get(frame.arbitration_id)
        if not drives:
            self.foreign_rejects[reason] = self.foreign_rejects.get(reason, 0) + 1
            return
        for d in drives:
            d.on_reject(reason, self._t)
        self._collect()
