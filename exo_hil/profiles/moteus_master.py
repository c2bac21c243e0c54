"""The drive master of the ``moteus`` profile: the mjbots register protocol on CAN FD.

It offers the session what :class:`~exo_hil.profiles.exo_master.DriveMaster` offers, in
the moteus protocol's fixed layouts (:mod:`exo_hil.profiles.moteus_frames`):

- **torque commands** (:meth:`MoteusMaster.send_torques`): mode POSITION with a NaN
  position, kp and kd scales 0 and the torque as feed-forward, with the configured
  max torque, watchdog timeout and velocity limit in every frame; DISABLE / READY /
  QUICK_STOP / FAULT_RESET as mode STOPPED (a moteus has no separate ready state:
  a drive stopped after a READY request is reported READY; its stop clears latched
  faults);
- **the cycle** (:meth:`MoteusMaster.send_sync`): one query per drive (mode, fault;
  position, velocity, torque at int32); the replies are the statuses;
- **bring-up** (:meth:`MoteusMaster.wait_for_drives`): a STOPPED command and a query
  to every drive until each answers;
- **limits read back** (:meth:`MoteusMaster.read_param`): the max torque 0x025, the
  watchdog timeout 0x027 and the velocity limit 0x028 in effect. A moteus has no
  register for a torque slew limit, a position window, a stop mode, a heartbeat or
  an encoder resolution: :attr:`MoteusMaster.readback` lists what it can report, and
  the session says which settings went unverified;
- **e-stop** (:meth:`MoteusMaster.send_estop`): mode STOPPED to every drive.

No frame carries a CRC beyond CAN FD's, a counter or an authentication: the bus
must be isolated (``docs/drives.md``).
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Callable, Mapping, Sequence
from types import MappingProxyType
from typing import ClassVar

import can

from exo_hil.can.errors import FrameFormatError
from exo_hil.can.messages import (
    ControlWord,
    DriveState,
    DriveStatus,
    Emergency,
    FaultBits,
    Param,
    StopReason,
)
from exo_hil.errors import (
    HeartbeatTimeoutError,
    ParamTimeoutError,
    SessionError,
)
from exo_hil.profiles import moteus_frames as m
from exo_hil.profiles.moteus_frames import INT32, Mode, Register
from exo_hil.profiles.polling import MasterCounters, PollingMaster

log = logging.getLogger(__name__)
TAU = 2.0 * math.pi
#: exo-hil's registers of the virtual drives (absent on a real moteus)
DEFECTS_REGISTER, CLAMPS_REGISTER, REJECTS_REGISTER = 0x7F0, 0x7F1, 0x7F2
#: what a moteus can report of the session's read-back: param -> (register, to SI)
READABLE: dict[Param, tuple[int, float]] = {
    Param.TORQUE_LIMIT_NM: (Register.COMMAND_MAX_TORQUE, 1.0),
    Param.WATCHDOG_TIMEOUT_S: (Register.COMMAND_TIMEOUT, 1.0),
    Param.VELOCITY_LIMIT_RAD_S: (Register.COMMAND_VELOCITY_LIMIT, TAU),
    Param.DEFECTS: (DEFECTS_REGISTER, 1.0),
    Param.CLAMP_COUNT: (CLAMPS_REGISTER, 1.0),
    Param.REJECT_COUNT: (REJECTS_REGISTER, 1.0),
}
#: the session's checks a moteus cannot support, and why (docs/drives.md)
UNSUPPORTED_CHECKS: Mapping[str, str] = MappingProxyType(
    {
        "bus watch": "moteus frames carry no counter or MAC: another master's or a "
        "forger's frames look like this master's (isolate the bus)",
        "command echo": "the query replies do not say which command the drive applied",
        "settings digests": "a moteus reports no settings digest: the limits it can "
        "report are read back once, before the drives are enabled",
    }
)
#: moteus fault code -> the fault bits of the exo vocabulary
FAULTS = {39: FaultBits.POSITION_LIMIT, 35: FaultBits.ENCODER, 33: FaultBits.OVER_TORQUE}


def reply_lsb(signal: str) -> float:
    """The resolution of a query reply's ``signal`` ("Torque", "Position", "Velocity":
    int32 registers), in SI units."""
    registers = {"Torque": (Register.TORQUE, 1.0), "Position": (Register.POSITION, TAU),
                 "Velocity": (Register.VELOCITY, TAU)}  # fmt: skip
    if signal not in registers:
        raise ValueError(f"status signal: expected Torque, Position or Velocity, got {signal!r}")
    register, to_si = registers[signal]
    return m.SCALES[register][INT32] * to_si


class MoteusMaster(PollingMaster):
    """moteus master for the drives ``node_ids`` on ``bus`` (see the module docstring)."""

    #: the session's read-back parameters a moteus can report
    readback = frozenset(READABLE)
    #: the session's checks a moteus cannot support, and why (docs/drives.md)
    unsupported_checks: ClassVar[Mapping[str, str]] = UNSUPPORTED_CHECKS

    def __init__(
        self,
        bus: can.BusABC,
        node_ids: Sequence[int],
        *,
        torque_limit_nm: Sequence[float],
        watchdog_timeout_s: float,
        velocity_limit_rad_s: Sequence[float],
        listener: can.Listener | None = None,
        service: Callable[[], object] | None = None,
        monotonic: Callable[[], float] = time.monotonic,
    ) -> None:
        self.bus = bus
        self.node_ids = tuple(node_ids)
        self._index = {node: i for i, node in enumerate(self.node_ids)}
        self.torque_limit_nm = tuple(torque_limit_nm)
        self.watchdog_timeout_s = watchdog_timeout_s
        self.velocity_limit_rev_s = tuple(v / TAU for v in velocity_limit_rad_s)
        self.listener = listener
        self.service = service
        self._now = monotonic
        self.counters = MasterCounters()
        self.statuses: list[DriveStatus | None] = [None] * len(self.node_ids)
        #: the latest value of every register each drive replied with, and its read errors
        self.replies: dict[int, dict[int, float]] = {}
        self.read_errors: dict[int, set[int]] = {}
        self.interrupted = False
        self.last_command_counter = 0
        self._commands = 0
        self._faults: dict[int, FaultBits] = {}
        self._control: dict[int, ControlWord] = {}
        self._send_batch: Callable[[list[can.Message]], None] | None = getattr(
            bus, "send_batch", None
        )

    # ------------------------------------------------------------------ sending
    def _command(self, node: int, torque_nm: float, control: ControlWord) -> can.Message:
        # the limits go with every command, STOPPED included: the drive holds them
        i = self._index[node]
        enable = control is ControlWord.ENABLE
        return m.command(
            node,
            Mode.POSITION if enable else Mode.STOPPED,
            torque_nm=torque_nm if enable else 0.0,
            max_torque_nm=self.torque_limit_nm[i],
            timeout_s=self.watchdog_timeout_s,
            velocity_limit_rev_s=self.velocity_limit_rev_s[i],
        )

    def _queries(self) -> list[can.Message]:
        return [m.query(node) for node in self.node_ids]

    def send_sync(self) -> None:
        """Start a cycle: one query per drive (the first drive's is the cycle's sample)."""
        self._send_frames(self._queries())

    def send_torques(
        self,
        torques_nm: Sequence[float],
        control: ControlWord | Sequence[ControlWord],
        *,
        then_sync: bool = False,
    ) -> int:
        """One command frame per drive; return the command count (mod 256)."""
        controls = ControlWord.per_drive(control, len(self.node_ids))
        frames = [
            self._command(node, float(tau), ctl)
            for node, tau, ctl in zip(self.node_ids, torques_nm, controls, strict=True)
        ]
        self._control.update(zip(self.node_ids, controls, strict=True))
        if then_sync:
            frames += self._queries()
        self._send_frames(frames)
        self._commands = (self._commands + 1) % 256
        self.last_command_counter = self._commands
        return self._commands

    def send_estop(self, reason: StopReason) -> None:
        """Mode STOPPED to every drive (a moteus has no e-stop frame)."""
        log.warning("STOPPED to every drive (%s)", reason.name)
        self._send_frames([self._command(n, 0.0, ControlWord.DISABLE) for n in self.node_ids])

    # ---------------------------------------------------------------- receiving
    def _handle(self, frame: can.Message) -> None:
        fid = frame.arbitration_id
        node, dest = (fid >> 8) & 0x7F, fid & 0x7F
        if frame.is_error_frame or fid >> 15 or dest != m.MASTER_ID or node not in self._index:
            return
        if self.listener is not None:
            frame.is_rx = True
            self.listener.on_message_received(frame)
        self.counters.frames_received += 1
        try:
            if not frame.is_fd:
                raise m.ProtocolError("a classic frame: moteus replies are CAN FD")
            subframes = list(m.parse(bytes(frame.data)))
        except m.ProtocolError as err:
            self.counters.reject(FrameFormatError(f"drive {node}: {err}"))
            return
        self.counters.consecutive_rejects = 0
        values: dict[int, float] = {}
        for sub in subframes:
            if sub.kind == "reply":
                values.update((sub.start + k, v) for k, v in enumerate(sub.values))
            elif sub.kind == "read_error":
                self.read_errors.setdefault(node, set()).add(sub.start)
        self.replies.setdefault(node, {}).update(values)
        if {Register.MODE, Register.POSITION, Register.VELOCITY, Register.TORQUE} <= set(values):
            self._status(node, values)

    def _status(self, node: int, values: dict[int, float]) -> None:
        mode = int(values[Register.MODE])
        code = int(values.get(Register.FAULT, 0) or 0)
        if mode == Mode.POSITION:
            state = DriveState.ENABLED
        elif mode in (Mode.STOPPED, Mode.ZERO_VELOCITY):
            # a moteus has no "ready to switch on": stopped after a READY request is it
            ready = self._control.get(node) is ControlWord.READY
            state = DriveState.READY if ready else DriveState.DISABLED
        else:  # FAULT, TIMEOUT, or a mode the profile never commands
            state = DriveState.FAULT
        faults = FaultBits.NONE
        if state is DriveState.FAULT:
            faults = (
                FaultBits.WATCHDOG if mode == Mode.TIMEOUT else FAULTS.get(code, FaultBits.INTERNAL)
            )
            if self._faults.get(node) != faults:
                self.counters.emergencies.append(Emergency(node, faults, state, code, 0))
                log.warning("drive %d: mode %d, fault code %d", node, mode, code)
        self._faults[node] = faults
        self.statuses[self._index[node]] = DriveStatus(
            node,
            values[Register.POSITION] * TAU,
            values[Register.VELOCITY] * TAU,
            values[Register.TORQUE],
            state,
            faults,
            self._commands,
            0,
        )

    def collect_statuses(self, timeout_s: float) -> list[DriveStatus]:
        """Wait for this cycle's reply of every drive (call after :meth:`send_sync`)."""
        self.statuses = [None] * len(self.node_ids)
        return self._await_statuses(timeout_s, "query reply")

    # ------------------------------------------------------------------ registers
    def read_register(self, node: int, register: int, timeout_s: float = 0.5) -> float | None:
        """One register (int32); None when the drive answers it with a read error."""
        self.replies.get(node, {}).pop(register, None)
        self.read_errors.get(node, set()).discard(register)
        self._send_frames(
            [m.frame(m.MASTER_ID, node, m.read(register, INT32, 1), reply_wanted=True)]
        )

        def answered() -> bool:
            return register in self.replies.get(node, {}) or register in self.read_errors.get(
                node, set()
            )

        if not self._wait(answered, timeout_s, abortable=True):
            raise ParamTimeoutError(
                f"drive {node} did not answer a read of register 0x{register:03X} "
                f"within {timeout_s:g} s"
            )
        return self.replies[node].get(register)

    def read_param(self, node: int, param: Param, timeout_s: float = 0.5) -> float:
        """A read-back parameter in SI units (see :attr:`readback`)."""
        spec = READABLE.get(param)
        if spec is None:
            raise SessionError(f"a moteus has no register for {param.name}")
        register, factor = spec
        value = self.read_register(node, register, timeout_s)
        if value is None:
            if param is Param.DEFECTS:
                return 0.0  # a real moteus: no defect switch
            raise SessionError(f"drive {node} has no register 0x{register:03X} ({param.name})")
        if math.isnan(value) and param in (Param.WATCHDOG_TIMEOUT_S, Param.VELOCITY_LIMIT_RAD_S):
            return math.inf  # NaN: no limit in the command
        return value * factor

    def write_param(self, node: int, param: Param, value: float, timeout_s: float = 0.5) -> bool:
        """The moteus profile writes its limits with every command: only the max torque
        can be changed here (False for the rest)."""
        if param is not Param.TORQUE_LIMIT_NM:
            return False
        i = self._index[node]
        limits = list(self.torque_limit_nm)
        limits[i] = float(value)
        self.torque_limit_nm = tuple(limits)
        return True

    # ------------------------------------------------------------------ phases
    def wait_for_drives(self, timeout_s: float, sync_period_s: float) -> None:
        """A STOPPED command and a query to every drive, until each answers."""
        deadline = self._now() + timeout_s
        while True:
            self.statuses = [None] * len(self.node_ids)
            self._send_frames([self._command(n, 0.0, ControlWord.DISABLE) for n in self.node_ids])
            self.send_sync()
            if self._wait(
                lambda: all(s is not None for s in self.statuses),
                max(sync_period_s, 0.01),
                abortable=True,
            ):
                return
            if self._now() >= deadline:
                missing = [
                    n for n, s in zip(self.node_ids, self.statuses, strict=True) if s is None
                ]
                raise HeartbeatTimeoutError(
                    f"moteus drive(s) {missing} did not answer a query within {timeout_s:g} s"
                )

    def status_lsb(self, node: int, signal: str) -> float:
        """The resolution of ``signal`` in the query reply (int32 registers), SI units."""
        del node  # every drive is queried with the same layout
        return reply_lsb(signal)
