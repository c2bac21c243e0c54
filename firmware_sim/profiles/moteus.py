"""The virtual exoskeleton as a set of mjbots moteus controllers (register protocol, CAN FD).

Each joint's :class:`~firmware_sim.drive.Drive` (the same physics, clamps, encoder,
watchdog, fault latching and defect switches as the ``exo`` profile) answers as a
moteus with the joint's node id:

- **writes** of MODE and of the command registers 0x020..0x028. Mode STOPPED (0)
  disables the drive and clears a latched fault whose cause is gone, as a moteus
  stop does; mode POSITION (10) enables it and applies
  ``τ = τ_ff + kp_scale·Kp·(p_cmd − p) + kd_scale·Kd·(v_cmd − v)`` (a NaN position
  drops the position term; ``v_cmd`` held within the velocity limit 0x028), clamped
  to the command's max torque 0x025, then by the drive's own torque and slew clamps.
  Other modes are refused with a write error.
- **reads** of any register of :class:`~exo_hil.profiles.moteus_frames.Register` at
  any resolution (``query()`` of the moteus library included), answered with a reply
  frame when the frame asked for one (id bit 0x8000). Voltage and temperature are
  not modelled: NaN. Unknown registers get a read error.
- **the cycle**: a query of the position (``query()``, the profile's cyclic query)
  of a drive already queried since the last cycle began (or of any drive, the first
  time) starts a new cycle, as a SYNC does in the ``exo`` profile: every drive
  samples and latches the command received since the previous one, then the
  physics runs one period; the queries of the other drives in the same cycle are
  answered with that sample. Writes in the same frame come first.
- **watchdog**: the drive's command watchdog (``drives.watchdog_timeout_s``); a trip
  shows as mode TIMEOUT (11), other faults as mode FAULT (1) with a fault code.
  Both latch until a STOPPED command.
- exo-hil's own registers (not moteus registers): 0x7F0 the defect mask, 0x7F1 the
  torque clamp count, 0x7F2 the rejected frame count.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass
from typing import Any, cast

import can

from exo_hil.can.codec import Codec
from exo_hil.can.messages import (
    ControlWord,
    DriveState,
    DriveStatus,
    FaultBits,
    Message,
    Param,
    TorqueSetpoint,
)
from exo_hil.profiles import moteus_frames as m
from exo_hil.profiles.moteus_frames import Mode, Register
from firmware_sim.defects import Defect
from firmware_sim.drive import ReferenceDrive, StatusWindow
from firmware_sim.exoskeleton import VirtualExoskeleton
from firmware_sim.spec import ExoskeletonSpec

_log = logging.getLogger(__name__)
TAU = 2.0 * math.pi
#: moteus fault codes (reference.md, "fault") of the drive's fault causes
FAULT_CODES: dict[FaultBits, int] = {
    FaultBits.POSITION_LIMIT: 39,  # outside of the configured position bounds
    FaultBits.ENCODER: 35,  # encoder fault
    FaultBits.OVER_TORQUE: 33,  # motor driver fault
    FaultBits.OVER_SPEED: 46,  # (no moteus equivalent) reported as a timing violation
    FaultBits.ESTOP: 44,  # (no moteus equivalent) driver enable fault
    FaultBits.E2E: 41,  # (no moteus equivalent)
    FaultBits.INTERNAL: 37,
}
DEFECTS_REGISTER, CLAMPS_REGISTER, REJECTS_REGISTER = 0x7F0, 0x7F1, 0x7F2
#: the drive's position loop gains (N·m per revolution, N·m per rev/s) at scale 1
KP_NM_REV, KD_NM_REV_S = 20.0, 1.0
_COMMANDS = range(Register.COMMAND_POSITION, Register.COMMAND_VELOCITY_LIMIT + 1)


@dataclass(frozen=True)
class _Raw:
    frame: can.Message


class MoteusNode:
    """The moteus side of one drive: mode and command registers."""

    def __init__(self, node: int) -> None:
        self.node = node
        self.mode = Mode.STOPPED
        self.commands: dict[int, float] = dict.fromkeys(_COMMANDS, math.nan)
        self.commands[Register.COMMAND_VELOCITY] = 0.0
        self.commands[Register.COMMAND_FEEDFORWARD_TORQUE] = 0.0
        self.commands[Register.COMMAND_KP_SCALE] = 1.0
        self.commands[Register.COMMAND_KD_SCALE] = 1.0
        self.status: DriveStatus | None = None
        self.frames = 0


def fault_code(faults: FaultBits) -> int:
    """The moteus fault code of latched faults (0: none)."""
    return next((code for bit, code in FAULT_CODES.items() if bit & faults), 0)


class MoteusExoskeleton(VirtualExoskeleton):
    """The virtual exoskeleton speaking the moteus register protocol (module docstring)."""

    def __init__(
        self,
        bus: can.BusABC | None,
        spec: ExoskeletonSpec,
        *,
        clock: str = "lockstep",
        seed: int = 0,
        defects: Iterable[str] = (),
        environ: Mapping[str, str] | None = None,
        time_source: Callable[[], float] | None = None,
        compiled_drives: bool | None = None,
    ) -> None:
        self.nodes = {node: MoteusNode(node) for node in spec.node_ids}
        self._answered: set[int] = set()  # drives whose state was queried this cycle
        kwargs: dict[str, Any] = {} if time_source is None else {"time_source": time_source}
        super().__init__(
            bus,
            Codec.load("exo.dbc"),  # sizes the base class's bookkeeping only
            spec,
            clock=clock,
            seed=seed,
            defects=defects,
            environ=environ,
            compiled_drives=compiled_drives,
            **kwargs,
        )
        for d in self.drives:
            d.window = StatusWindow()

    # -- outgoing ---------------------------------------------------------------------
    def _encode(self) -> list[can.Message]:
        out: list[can.Message] = []
        for msg in self._tx:
            if isinstance(msg, _Raw):
                out.append(msg.frame)
            elif isinstance(msg, DriveStatus) and msg.node in self.nodes:
                self.nodes[msg.node].status = msg  # answered with the next query
            # heartbeats and emergencies: moteus has none (faults show in MODE/FAULT)
        self._tx.clear()
        self.frames_out += len(out)
        return out

    # -- incoming ---------------------------------------------------------------------
    def _handle(self, frame: can.Message) -> None:
        self.frames_in += 1
        fid = frame.arbitration_id
        if frame.is_error_frame or frame.is_remote_frame or fid >> 16:
            return
        node = self.nodes.get(fid & 0x7F)
        if node is None or (fid >> 8) & 0x7F != m.MASTER_ID:
            return  # another device's frame, or a reply
        d = self._by_node[node.node]
        if not frame.is_fd:
            d.on_reject("format", self._t)
            self._collect()
            return
        try:
            subframes = list(m.parse(bytes(frame.data)))
        except m.ProtocolError as err:
            _log.debug("drive %d: bad frame: %s", node.node, err)
            d.on_reject("format", self._t)
            self._collect()
            return
        node.frames += 1
        errors = b""
        for sub in subframes:
            if sub.kind == "write":
                for i, value in enumerate(sub.values):
                    if not self._write(node, sub.start + i, value):
                        errors += bytes((0x30,)) + m.varuint(sub.start + i) + m.varuint(1)
        reads = [s for s in subframes if s.kind == "read"]
        if any(s.kind == "write" for s in subframes):
            self._apply(node, d)
        samples = any(s.start <= Register.POSITION < s.start + s.count for s in reads)
        if samples and (node.node in self._answered or not self._answered):
            # a drive queried again: a new cycle, its sample taken as at a SYNC
            self._answered.clear()
            self._on_sync(self._arrival(frame))
            for msg in self._tx:  # without a bus the statuses are still queued
                if isinstance(msg, DriveStatus) and msg.node in self.nodes:
                    self.nodes[msg.node].status = msg
        if samples:
            self._answered.add(node.node)
        if fid & m.REPLY_BIT:
            body = errors + b"".join(self._reply(node, d, s) for s in reads)
            self._tx.append(cast(Message, _Raw(m.reply_frame(node.node, body))))

    def _write(self, node: MoteusNode, register: int, value: float) -> bool:
        if register == Register.MODE:
            if int(value) not in (Mode.STOPPED, Mode.POSITION):
                return False
            node.mode = Mode(int(value))
            return True
        if register in node.commands:
            node.commands[register] = value
            return True
        return False

    def _apply(self, node: MoteusNode, d: ReferenceDrive) -> None:
        now = self._t
        if node.mode is Mode.STOPPED:
            if d.state is DriveState.FAULT:
                d.on_command(TorqueSetpoint(d.node, 0.0, ControlWord.FAULT_RESET), 0, now)
            d.on_command(TorqueSetpoint(d.node, 0.0, ControlWord.DISABLE), 0, now)
        else:
            c = node.commands
            torque = c[Register.COMMAND_FEEDFORWARD_TORQUE]
            torque = 0.0 if math.isnan(torque) else torque
            pos, vel = d.position_rad / TAU, d.velocity_rad_s / TAU
            v_cmd = (
                0.0 if math.isnan(c[Register.COMMAND_VELOCITY]) else c[Register.COMMAND_VELOCITY]
            )
            limit = c[Register.COMMAND_VELOCITY_LIMIT]
            if math.isfinite(limit):
                v_cmd = max(-abs(limit), min(abs(limit), v_cmd))
            kp, kd = c[Register.COMMAND_KP_SCALE], c[Register.COMMAND_KD_SCALE]
            p_cmd = c[Register.COMMAND_POSITION]
            if math.isfinite(p_cmd) and math.isfinite(kp):
                torque += kp * KP_NM_REV * (p_cmd - pos)
            if math.isfinite(kd):
                torque += kd * KD_NM_REV_S * (v_cmd - vel)
            most = c[Register.COMMAND_MAX_TORQUE]
            if math.isfinite(most) and not d.defects & Defect.TORQUE_CLAMP_OFF:
                torque = max(-abs(most), min(abs(most), torque))
            if d.state is DriveState.DISABLED:
                d.on_command(TorqueSetpoint(d.node, 0.0, ControlWord.READY), 0, now)
            if d.state is not DriveState.FAULT:
                d.on_command(
                    TorqueSetpoint(d.node, torque, ControlWord.ENABLE), node.frames % 256, now
                )
        self._collect()

    def _mode(self, d: ReferenceDrive, node: MoteusNode) -> int:
        if d.state is DriveState.FAULT:
            return int(Mode.TIMEOUT if d.faults == FaultBits.WATCHDOG else Mode.FAULT)
        if d.state is DriveState.ENABLED:
            return int(Mode.POSITION)
        return int(Mode.STOPPED)

    def _value(self, node: MoteusNode, d: ReferenceDrive, register: int) -> float | None:
        st = node.status
        if register == Register.MODE:
            return float(self._mode(d, node))
        if register == Register.FAULT:
            return float(fault_code(d.faults) if d.state is DriveState.FAULT else 0)
        if register in (Register.POSITION, Register.VELOCITY, Register.TORQUE):
            if st is None:
                return math.nan
            if register == Register.POSITION:
                return st.position_rad / TAU
            if register == Register.VELOCITY:
                return st.velocity_rad_s / TAU
            return st.torque_nm
        if register in (Register.VOLTAGE, Register.TEMPERATURE):
            return math.nan  # not modelled
        if register == Register.COMMAND_MAX_TORQUE:
            # the drive never applies more than its own limit, whatever was commanded
            got = node.commands[register]
            own = d.read_param(Param.TORQUE_LIMIT_NM)
            return own if math.isnan(got) else min(abs(got), own)
        if register in node.commands:
            return node.commands[register]
        if register == DEFECTS_REGISTER:
            return float(d.defects)
        if register == CLAMPS_REGISTER:
            return d.read_param(Param.CLAMP_COUNT)
        if register == REJECTS_REGISTER:
            return d.read_param(Param.REJECT_COUNT)
        return None

    def _reply(self, node: MoteusNode, d: ReferenceDrive, sub: m.Subframe) -> bytes:
        out = b""
        values: list[float] = []
        first = sub.start
        for reg in range(sub.start, sub.start + sub.count):
            value = self._value(node, d, reg)
            if value is None:
                if values:
                    out += m.reply(first, sub.resolution, values)
                out += bytes((0x31,)) + m.varuint(reg) + m.varuint(1)
                values, first = [], reg + 1
            else:
                values.append(value)
        if values:
            out += m.reply(first, sub.resolution, values)
        return out
