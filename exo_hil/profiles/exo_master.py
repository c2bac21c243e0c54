"""The drive master: speaks the exo-hil protocol to a set of drives over one bus.

It knows the protocol (SYNC, torque commands, statuses, heartbeats, parameters,
e-stop) but not the control law: the session (:mod:`exo_hil.runtime.session`) feeds
it torques and reads back what the drives report. Every frame it sends or receives
is handed to an optional ``can.Listener`` (the session recorder), so the log sees
both directions of the bus.

Received frames are checked by the shared codec (DLC, CRC, ranges) and by a
per-id :class:`~exo_hil.can.e2e.CounterMonitor` (stale and repeated counters); a
frame that fails is counted and dropped, never used.

Before anything else the master starts a session with every drive
(:meth:`DriveMaster.start_session`, :mod:`exo_hil.can.secoc`): each drive sends a
fresh challenge, the master answers with its session nonce, MAC'd under the
installation key. From then on every SYNC, torque command and parameter request
carries a fresh 32-bit freshness value (its low bits are the E2E counter) and, on
CAN FD, a 64-bit MAC; a new master (the next ``exo-hil run``) simply starts a new
session.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable, Sequence
from typing import Protocol

import can

from exo_hil.can.batch import SendBatch, batch_io
from exo_hil.can.codec import Codec
from exo_hil.can.constructors import compile_constructor
from exo_hil.can.e2e import CounterMonitor
from exo_hil.can.messages import (
    ControlWord,
    DriveStatus,
    Emergency,
    EStop,
    Heartbeat,
    Param,
    ParamRequest,
    ParamResponse,
    ParamStatus,
    SessionRequest,
    SessionResponse,
    SessionStart,
    SessionStatus,
    StopReason,
    Sync,
    TorqueCommand,
    TorqueSetpoint,
)
from exo_hil.can.secoc import Sealer
from exo_hil.errors import (
    FrameError,
    HeartbeatTimeoutError,
    ParamTimeoutError,
    SessionError,
    SessionRefusedError,
)
from exo_hil.profiles.polling import MasterCounters, PollingMaster

log = logging.getLogger(__name__)

#: positional constructors of the command's frozen dataclasses, ~4x faster than theirs
_make_setpoint = compile_constructor(TorqueSetpoint)
_make_command = compile_constructor(TorqueCommand)


_REFUSALS = {
    SessionStatus.REFUSED_AUTH: "its MAC did not verify (the drive has another key: provision "
    "the installation key, see docs/safety.md)",
    SessionStatus.REFUSED_STATE: "it is not disabled (another master is running it)",
    SessionStatus.REFUSED_DIGEST: "it speaks another protocol (DBC digest)",
    SessionStatus.REFUSED_NO_CHALLENGE: "it had no challenge outstanding",
}

#: session starts tried before a drive's refusal of the MAC is final (a challenge that
#: crossed the master's start on the bus is the benign cause)
_START_ATTEMPTS = 3


class FrameWatch(Protocol):
    """What watches the bus for other senders (:class:`exo_hil.runtime.monitor.BusWatch`)."""

    accepted: dict[int, bytes | bytearray]

    def foreign(self, frame: can.Message) -> bool: ...

    def rejected(self, frame: can.Message, err: FrameError) -> None: ...


class DriveMaster(PollingMaster):
    """Protocol master for the drives ``node_ids`` on ``bus``.

    Parameters
    ----------
    bus
        Any python-can bus.
    codec
        The shared codec of the bus's DBC.
    node_ids
        The drives this master controls, in joint order.
    listener
        Receives every frame sent and received (e.g. the MCAP recorder).
    service
        Called after every send and while waiting, in the in-process mode, to let
        the virtual exoskeleton (running in the same thread) handle the frames.
    """

    _send_batch: SendBatch  # the bus's batch send (exo_hil.can.batch): always one

    def __init__(
        self,
        bus: can.BusABC,
        codec: Codec,
        node_ids: Sequence[int],
        *,
        listener: can.Listener | None = None,
        service: Callable[[], object] | None = None,
        monotonic: Callable[[], float] = time.monotonic,
        key: bytes | None = None,
        nonce_source: Callable[[int], bytes] | None = None,
        reply_timeout_s: float = 0.5,
    ) -> None:
        self.bus = bus
        #: longest wait for a drive's answer to a request (session start, parameter)
        self.reply_timeout_s = reply_timeout_s
        self.codec = codec
        self.node_ids = tuple(node_ids)
        self._index = {node: i for i, node in enumerate(self.node_ids)}
        self._drive_ids = codec.drive_frame_ids  # what the DBC says drives send
        self.listener = listener
        self.service = service
        self._now = monotonic
        self._modulus = codec.counter_modulus
        self._tx_counter = {"estop": 0, "session": 0}
        self.sealer = (
            Sealer(codec, key)
            if nonce_source is None
            else Sealer(codec, key, nonce_source=nonce_source)
        )
        self._sync_id = codec.frame_id(Sync)
        #: the statuses carry the drives' settings digest (CAN FD; classic CAN: heartbeats)
        self.status_digests = "SettingsDigest" in {
            s.name
            for s in codec.database.get_message_by_frame_id(
                codec.frame_id(DriveStatus, self.node_ids[0])
            ).signals
        }
        self._fresh: dict[object, int] = {}
        self._challenges: dict[int, SessionResponse] = {}
        self._outcomes: dict[int, SessionResponse] = {}
        self._monitor = CounterMonitor(codec.counter_modulus)
        self.counters = MasterCounters()
        self.statuses: list[DriveStatus | None] = [None] * len(self.node_ids)
        self.heartbeats: dict[int, Heartbeat] = {}
        self.param_responses: dict[tuple[int, Param], ParamResponse] = {}
        self.last_command_counter = 0
        #: told of every frame that is not a drive's, and of every rejected one
        self.watch: FrameWatch | None = None
        #: set (by a signal handler) to end a wait at once, with SessionInterrupted
        self.interrupted = False
        #: a cycle's frames in one hand-over each way (exovcan, loopback; else loops)
        self._send_batch, self._recv_batch = batch_io(bus)

    # ------------------------------------------------------------------ sending
    def _next(self, kind: str) -> int:
        value = self._tx_counter[kind]
        self._tx_counter[kind] = (value + 1) % self._modulus
        return value

    def _send_frames(self, frames: Sequence[can.Message]) -> None:
        listener = self.listener
        self._send_batch(frames)
        if listener is not None:
            for frame in frames:
                frame.is_rx = False  # python-can's default is rx; the log tells directions
                listener.on_message_received(frame)
        self.counters.frames_sent += len(frames)
        if self.service is not None:
            self.service()

    def _sealed(self, frames: list[can.Message], stream: object) -> list[can.Message]:
        """``frames`` with their MAC for the next freshness value of ``stream``."""
        sealer = self.sealer
        for frame in frames:
            sealer.seal(frame, self._fresh[stream])
        return frames

    def _freshness(self, stream: object) -> int:
        """The next freshness value of ``stream`` (one per frame id, or per group of
        ids sent together); its low bits are the frames' E2E counter."""
        value = self.sealer.next_freshness(stream)
        self._fresh[stream] = value
        return value

    def _sync_frames(self) -> list[can.Message]:
        fresh = self._freshness("sync")
        return self._sealed(self.codec.encode(Sync(counter=fresh % self._modulus)), "sync")

    def send_sync(self) -> None:
        """Start a cycle: every drive samples, answers and applies its last command."""
        self._send_frames(self._sync_frames())

    def send_torques(
        self,
        torques_nm: Sequence[float],
        control: ControlWord | Sequence[ControlWord],
        *,
        then_sync: bool = False,
    ) -> int:
        """Send one torque setpoint and control word per joint; return the counter used.

        With ``then_sync`` the next cycle's SYNC follows in the same transmission.
        """
        controls = ControlWord.per_drive(control, len(self.node_ids))
        setpoint = _make_setpoint
        setpoints = tuple(
            [
                setpoint(node, float(tau), ctl)
                for node, tau, ctl in zip(self.node_ids, torques_nm, controls, strict=True)
            ]
        )
        fresh = self._freshness("cmd")
        counter = fresh % self._modulus
        frames = self._sealed(self.codec.encode(_make_command(counter, setpoints)), "cmd")
        if then_sync:
            frames += self._sync_frames()
        self._send_frames(frames)
        self.last_command_counter = counter
        return counter

    def send_estop(self, reason: StopReason) -> None:
        """Broadcast the emergency stop (highest-priority frame)."""
        self._send_frames(self.codec.encode(EStop(reason=reason, counter=self._next("estop"))))

    # ---------------------------------------------------------------- receiving
    def _handle(self, frame: can.Message) -> None:
        fid = frame.arbitration_id
        if frame.is_error_frame or fid not in self._drive_ids:
            # not a drive's frame: the master never receives its own, so another node's
            self._foreign(frame)
            return
        if self.listener is not None:
            # SocketCAN marks every frame that came from this host (all of vcan) as not
            # rx; what the master receives is rx by definition
            frame.is_rx = True
            self.listener.on_message_received(frame)
        self.counters.frames_received += 1
        try:
            msg = self.codec.decode(frame)
            self._monitor.check(fid, msg.counter)
        except FrameError as err:
            self.counters.reject(err)
            log.debug("rejected frame 0x%03X: %s", fid, err)
            if self.watch is not None:
                self.watch.rejected(frame, err)
            return
        self.counters.consecutive_rejects = 0
        if self.watch is not None:
            self.watch.accepted[fid] = frame.data
        if isinstance(msg, DriveStatus):
            i = self._index.get(msg.node)
            if i is not None:
                self.statuses[i] = msg
        elif isinstance(msg, Heartbeat):
            self.heartbeats[msg.node] = msg
        elif isinstance(msg, Emergency):
            self.counters.emergencies.append(msg)
            log.warning(
                "drive %d emergency: faults %s, state %s",
                msg.node,
                msg.faults.name or int(msg.faults),
                msg.state.name,
            )
        elif isinstance(msg, ParamResponse):
            self.param_responses[(msg.node, msg.param)] = msg
        elif isinstance(msg, SessionResponse):
            if msg.status is SessionStatus.CHALLENGE:
                self._challenges[msg.node] = msg
            else:
                self._outcomes[msg.node] = msg

    def _foreign(self, frame: can.Message) -> None:
        """Log a frame of another sender (as such, where the listener can) and tell the
        watch."""
        listener = self.listener
        if listener is not None:
            frame.is_rx = True
            getattr(listener, "on_foreign_frame", listener.on_message_received)(frame)
        if self.watch is not None:
            self.watch.foreign(frame)

    def poll(self, timeout_s: float = 0.0) -> int:
        """Handle every frame already received (waiting up to ``timeout_s`` for one)."""
        handled = 0
        frames = self._recv_batch(timeout_s)
        while frames:
            for frame in frames:
                self._handle(frame)
            handled += len(frames)
            frames = self._recv_batch(0.0)
        return handled

    def collect_statuses(self, timeout_s: float) -> list[DriveStatus]:
        """Wait for this cycle's status of every drive (call after :meth:`send_sync`)."""
        self.statuses = [None] * len(self.node_ids)
        # in lockstep the answers are usually already queued: one poll finds them
        return self._await_statuses(timeout_s, "status", " of SYNC")

    # ------------------------------------------------------------------ phases
    def wait_for_drives(self, timeout_s: float, sync_period_s: float) -> None:
        """Wait until every drive has shown up (heartbeat or status).

        SYNCs are sent every ``sync_period_s`` meanwhile, so drives that only speak on
        SYNC (a lockstep virtual exoskeleton) answer too.
        """
        deadline = self._now() + timeout_s
        self.start_session(timeout_s, sync_period_s)
        seen: set[int] = set()
        while True:
            self.statuses = [None] * len(self.node_ids)
            self.send_sync()
            self._wait(lambda: False, sync_period_s, abortable=True)
            seen |= set(self.heartbeats)
            seen |= {n for n, s in zip(self.node_ids, self.statuses, strict=True) if s}
            missing = [n for n in self.node_ids if n not in seen]
            if not missing:
                return
            if self._now() >= deadline:
                raise HeartbeatTimeoutError(
                    f"drive(s) {missing} did not answer within {timeout_s:g} s "
                    f"(expected heartbeats or statuses from nodes {list(self.node_ids)})"
                )

    def start_session(
        self, timeout_s: float, period_s: float, reply_timeout_s: float | None = None
    ) -> int:
        """Start a session with every drive; returns the session nonce.

        A ``SessionRequest`` every ``period_s`` until every drive has sent its
        challenge (within ``timeout_s``: :class:`HeartbeatTimeoutError`, as drives
        that never showed up), then one authenticated ``SessionStart`` per drive and
        its answer (within ``reply_timeout_s``, by default the master's). A drive of
        another protocol digest, or one that refuses the start, is a
        :class:`SessionRefusedError`.
        """
        deadline = self._now() + timeout_s
        reply_s = self.reply_timeout_s if reply_timeout_s is None else reply_timeout_s
        digest = self.codec.protocol_digest
        for attempt in range(1, _START_ATTEMPTS + 1):
            self._challenges.clear()
            self._outcomes.clear()
            while True:
                counter = self._next("session")
                self._send_frames(self.codec.encode(SessionRequest(counter=counter)))
                self._wait(lambda: False, period_s, abortable=True)
                missing = [n for n in self.node_ids if n not in self._challenges]
                if not missing:
                    break
                if self._now() >= deadline:
                    raise HeartbeatTimeoutError(
                        f"drive(s) {missing} did not answer within {timeout_s:g} s "
                        f"(expected a session challenge from nodes {list(self.node_ids)})"
                    )
            for node in self.node_ids:
                theirs = self._challenges[node].protocol_digest
                if theirs != digest:
                    raise SessionRefusedError(
                        f"drive {node} speaks another protocol: DBC digest 0x{theirs:08X}, "
                        f"the master's 0x{digest:08X} (same DBC on both sides expected)"
                    )
            nonce = self.sealer.new_session()
            challenges = {n: self._challenges[n].nonce for n in self.node_ids}
            for node in self.node_ids:
                frames = self.codec.encode(SessionStart(node, digest, nonce, self._next("session")))
                for frame in frames:
                    self.sealer.seal_start(frame, challenges[node])
                self._send_frames(frames)
            self._wait(
                lambda: all(n in self._outcomes for n in self.node_ids),
                reply_s,
                abortable=True,
            )
            missing = [n for n in self.node_ids if n not in self._outcomes]
            if missing:
                raise HeartbeatTimeoutError(
                    f"drive(s) {missing} did not answer the session start within "
                    f"{reply_s:g} s (session.param_timeout_s)"
                )
            refused = {
                n: r.status
                for n, r in self._outcomes.items()
                if r.status is not SessionStatus.ACCEPTED
            }
            if not refused:
                log.debug("session 0x%016X started with drives %s", nonce, list(self.node_ids))
                return nonce
            retry = all(st is SessionStatus.REFUSED_AUTH for st in refused.values())
            if not retry or attempt == _START_ATTEMPTS:
                node, status = next(iter(sorted(refused.items())))
                raise SessionRefusedError(
                    f"drive {node} refused the session start: {_REFUSALS.get(status, status.name)}"
                )
        raise AssertionError("unreachable")

    def param_frame(
        self, node: int, param: Param, write: bool = False, value: float = 0.0
    ) -> can.Message:
        """The next authenticated ParamRequest frame for ``node`` (not sent)."""
        stream = ("param", node)
        fresh = self._freshness(stream)
        request = ParamRequest(node, param, write, float(value), fresh % self._modulus)
        return self._sealed(self.codec.encode(request), stream)[0]

    def command_frames(
        self, torques_nm: Sequence[float], control: ControlWord
    ) -> list[can.Message]:
        """The next authenticated torque command frame(s) (not sent; conformance
        crafts frames from them). Its freshness is used up, as if it had been sent."""
        fresh = self._freshness("cmd")
        sps = tuple(
            TorqueSetpoint(n, float(t), control)
            for n, t in zip(self.node_ids, torques_nm, strict=True)
        )
        frames = self.codec.encode(TorqueCommand(fresh % self._modulus, sps))
        self.last_command_counter = fresh % self._modulus
        return self._sealed(frames, "cmd")

    def read_param(self, node: int, param: Param, timeout_s: float = 0.5) -> float:
        """Read one drive parameter; :class:`ParamTimeoutError` if it does not answer."""
        key = (node, param)
        self.param_responses.pop(key, None)
        self._send_frames([self.param_frame(node, param)])
        if not self._wait(lambda: key in self.param_responses, timeout_s):
            raise ParamTimeoutError(
                f"drive {node} did not answer a read of {param.name} within {timeout_s:g} s"
            )
        response = self.param_responses[key]
        if response.status is not ParamStatus.OK:
            raise SessionError(f"drive {node} refused to read {param.name}: {response.status.name}")
        return response.value

    def status_lsb(self, node: int, signal: str) -> float:
        """The resolution of ``signal`` in ``node``'s DriveStatus frame (its DBC scale)."""
        from exo_hil.profiles import status_lsb

        return status_lsb(self.codec, node, signal)
