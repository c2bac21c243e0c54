"""The virtual exoskeleton as a set of CANopen CiA 402 drives (classic CAN).

Each joint's :class:`~firmware_sim.drive.Drive` (the same physics, clamps, encoder,
watchdog, fault latching and defect switches as the ``exo`` profile) sits behind a
CiA 301 / CiA 402 node:

- **NMT**: boot-up message, then pre-operational; start, stop, enter
  pre-operational, reset node and reset communication (each reset sends a boot-up
  message again; the drive keeps its parameters, as if they were stored). PDOs are
  exchanged only when operational. Leaving operational while the drive is enabled
  is the CiA 402 "abort connection" fault reaction (the drive's ESTOP fault).
- **SDO server** (expedited transfers) on every object of ``dbc/cia402.eds``. The
  limit objects are the drive's parameters (:mod:`exo_hil.profiles.cia402_od`);
  writes are range-checked by the drive and accepted only when it is disabled.
- **SYNC**: every drive samples, latches the RPDO received since the previous SYNC
  and sends TPDO1 (statusword, position, torque) and TPDO2 (velocity).
- **Heartbeat producer** at 0x1017 and **consumer** of the master's heartbeat at
  0x1016 sub 1: a master whose heartbeat stops faults an enabled drive (WATCHDOG),
  as does the RPDO deadline (0x1400 sub 5, the drive's command watchdog).
- **EMCY** on every new fault: an error code per cause, the error register, and the
  fault bits in the first vendor byte.
- **CiA 402 power state machine** by the controlword: shutdown, switch on, enable
  operation, disable voltage, quick stop (0x605A = 5: ramp, stay in quick stop
  active), fault reset (rising edge of bit 7), and the fault reaction 0x605E
  (0 = torque off at once, 1 = ramp at the torque slope).
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass
from typing import Any, cast

import can

from exo_hil.can.codec import Codec
from exo_hil.can.messages import (
    DriveState,
    DriveStatus,
    Emergency,
    FaultBits,
    Heartbeat,
    Message,
    Param,
    ParamRequest,
    ParamStatus,
    TorqueSetpoint,
)
from exo_hil.profiles import cia402_frames as f
from exo_hil.profiles.cia402_od import (
    CONSUMER_HEARTBEAT,
    ENCODER_INCREMENTS,
    MODES_DISPLAY,
    MODES_OF_OPERATION,
    OBJECT_PARAMS,
    PARAM_OBJECTS,
    RATED_TORQUE,
    Scaling,
    load_od,
)
from firmware_sim.defects import Defect
from firmware_sim.drive import ReferenceDrive, StatusWindow
from firmware_sim.exoskeleton import VirtualExoskeleton
from firmware_sim.spec import ExoskeletonSpec

_log = logging.getLogger(__name__)
_TRACE = 5

#: EMCY error code of each fault cause (CiA 301 / CiA 402 error code classes)
EMCY_CODES: dict[FaultBits, int] = {
    FaultBits.WATCHDOG: 0x8130,  # life guard / heartbeat error
    FaultBits.ESTOP: 0x8140,  # recovered from bus off / NMT: connection aborted
    FaultBits.POSITION_LIMIT: 0x8612,  # reference limit
    FaultBits.E2E: 0x8210,  # PDO not processed due to length error
    FaultBits.OVER_TORQUE: 0x8300,  # torque control
    FaultBits.ENCODER: 0x7305,  # incremental sensor fault
    FaultBits.OVER_SPEED: 0x8400,  # velocity speed controller
    FaultBits.INTERNAL: 0x6100,  # internal software
}
_INT32 = (-(1 << 31), (1 << 31) - 1)
_INT16 = (-(1 << 15), (1 << 15) - 1)
#: drive parameters written through the drive (range-checked, only when disabled)
_WRITABLE = frozenset(
    p for p in PARAM_OBJECTS if p not in (Param.DEFECTS, Param.CLAMP_COUNT, Param.REJECT_COUNT)
)
#: communication objects whose value is fixed by this drive (no dynamic mapping)
_FIXED = frozenset(
    (idx, sub)
    for idx in (0x1005, 0x1014, 0x1400, 0x1600, 0x1800, 0x1801, 0x1A00, 0x1A01)
    for sub in range(9)
) - {(0x1400, 5)}


def _clip(value: int, bounds: tuple[int, int]) -> int:
    lo, hi = bounds
    return lo if value < lo else hi if value > hi else value


@dataclass(frozen=True)
class _Raw:
    """A frame already built (SDO, NMT boot-up), queued among the drives' messages."""

    frame: can.Message


class Cia402Node:
    """The CANopen side of one drive: NMT state, object dictionary, controlword."""

    def __init__(self, node: int, od: Any) -> None:
        self.node = node
        self.od = od
        self.nmt = f.NmtState.BOOT_UP
        self.values: dict[tuple[int, int], Any] = {}
        for obj in od.values():
            members = [obj] if not hasattr(obj, "subindices") else list(obj.values())
            for var in members:
                if var.default is not None:
                    self.values[(var.index, var.subindex)] = var.default
        self.scaling = Scaling(int(self.values[RATED_TORQUE]), int(self.values[ENCODER_INCREMENTS]))
        self.controlword = 0
        self.target_raw = 0
        self.switched_on = False
        self.rpdos = 0
        self.master_heartbeat_s: float | None = None  # consumer armed by the first one

    def var(self, index: int, sub: int) -> Any:
        """The OD variable, or the SDO abort code why there is none."""
        if index not in self.od:
            return f.SdoAbort.OBJECT_MISSING
        obj = self.od[index]
        if hasattr(obj, "subindices") or not hasattr(obj, "data_type"):
            if sub not in obj.subindices:  # (an ODArray makes up any other sub-index)
                return f.SdoAbort.SUBINDEX_MISSING
            return obj.subindices[sub]
        return obj if sub == 0 else f.SdoAbort.SUBINDEX_MISSING

    @property
    def consumer_s(self) -> float:
        """The heartbeat consumer time for the master (0: not monitored)."""
        entry = int(self.values.get(CONSUMER_HEARTBEAT, 0))
        if (entry >> 16) & 0x7F != f.MASTER_NODE_ID:
            return 0.0
        return (entry & 0xFFFF) * 1e-3


class Cia402Exoskeleton(VirtualExoskeleton):
    """The virtual exoskeleton speaking CiA 301 / CiA 402 (see the module docstring).

    Parameters are those of :class:`~firmware_sim.exoskeleton.VirtualExoskeleton`
    but the codec: the frames come from the EDS ``eds`` (default ``cia402.eds``).
    """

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
        eds: str = "cia402.eds",
        compiled_drives: bool | None = None,
    ) -> None:
        self.nodes = {node: Cia402Node(node, load_od(node, eds)) for node in spec.node_ids}
        kwargs: dict[str, Any] = {} if time_source is None else {"time_source": time_source}
        # the exo codec only sizes the base class's bookkeeping: no exo frame is used
        super().__init__(
            bus,
            Codec.load("exo_classic.dbc"),
            spec,
            clock=clock,
            seed=seed,
            defects=defects,
            environ=environ,
            compiled_drives=compiled_drives,
            **kwargs,
        )
        for cn in self.nodes.values():  # the boot-up message is out (or had no bus)
            if cn.nmt is f.NmtState.BOOT_UP:
                cn.nmt = f.NmtState.PRE_OPERATIONAL
        for d in self.drives:
            cn = self.nodes[d.node]
            s = cn.scaling
            d.window = StatusWindow(
                velocity_max_rad_s=_INT32[1] * s.rad_per_increment,
                torque_max_nm=_INT16[1] * s.nm_per_unit,
            )
            # the drive enforces exactly what its objects say: each limit on the bus's
            # grid, rounded to the tighter side
            for param in _WRITABLE:
                raw = s.to_raw(param, d.read_param(param))
                got = d.on_param(ParamRequest(d.node, param, True, s.to_si(param, raw), 0))
                if got.status is not ParamStatus.OK:
                    raise ValueError(f"drive {d.node}: {param.name} {raw} refused: {got}")
            cn.values[CONSUMER_HEARTBEAT] = (f.MASTER_NODE_ID << 16) | round(
                3e3 * d.settings.heartbeat_period_s
            )
            cn.values[(0x1006, 0)] = round(self.period_s * 1e6)
        self._no_watchdog = bool(self.defects & Defect.WATCHDOG_OFF)

    # -- outgoing ---------------------------------------------------------------------
    def _encode(self) -> list[can.Message]:
        out: list[can.Message] = []
        for m in self._tx:
            if isinstance(m, _Raw):
                out.append(m.frame)
            elif isinstance(m, DriveStatus):
                out += self._tpdos(m)
            elif isinstance(m, Heartbeat):
                cn = self.nodes[m.node]
                out.append(f.heartbeat(m.node, cn.nmt))
                if cn.nmt is f.NmtState.BOOT_UP:
                    cn.nmt = f.NmtState.PRE_OPERATIONAL
            elif isinstance(m, Emergency):
                out.append(self._emcy(m))
        self._tx.clear()
        self.frames_out += len(out)
        return out

    def _tpdos(self, st: DriveStatus) -> list[can.Message]:
        cn = self.nodes[st.node]
        if cn.nmt is not f.NmtState.OPERATIONAL:
            return []
        s = cn.scaling
        d = self._by_node[st.node]
        sw = f.statusword_of(
            st.state,
            switched_on=cn.switched_on,
            ramping=st.state is DriveState.FAULT and d.torque_nm != 0,
        )
        pos = _clip(round(st.position_rad / s.rad_per_increment), _INT32)
        vel = _clip(round(st.velocity_rad_s / s.rad_per_increment), _INT32)
        tq = _clip(round(st.torque_nm / s.nm_per_unit), _INT16)
        return [f.tpdo1(st.node, sw, pos, tq), f.tpdo2(st.node, vel)]

    def _emcy(self, m: Emergency) -> can.Message:
        new = FaultBits(m.error_code) or m.faults
        code = next((c for bit, c in EMCY_CODES.items() if bit & new), 0x1000)
        comm = m.faults & (FaultBits.WATCHDOG | FaultBits.E2E | FaultBits.ESTOP)
        register = 0x01 | (0x10 if comm else 0) | (0x80 if not comm else 0)
        vendor = bytes((int(m.faults) & 0xFF, int(new) & 0xFF))
        return f.emcy(m.node, code, register, vendor)

    def _queue(self, frame: can.Message) -> None:
        self._tx.append(cast(Message, _Raw(frame)))

    # -- incoming ---------------------------------------------------------------------
    def _handle(self, frame: can.Message) -> None:
        self.frames_in += 1
        if frame.is_error_frame or frame.is_extended_id or frame.is_remote_frame:
            return
        fid = frame.arbitration_id
        data = bytes(frame.data)
        if fid == f.SYNC_ID:
            if len(data) > 1:
                self._foreign("dlc")
                return
            if any(cn.nmt is f.NmtState.OPERATIONAL for cn in self.nodes.values()):
                self._on_sync(self._arrival(frame))
        elif fid == f.NMT_ID:
            if len(data) != 2:
                self._foreign("dlc")
                return
            self._on_nmt(data[0], data[1])
        elif fid == f.HEARTBEAT_BASE + f.MASTER_NODE_ID:
            # on the real clock from its arrival, as the SYNCs the consumer is checked at
            # (read late, a heartbeat counted as fresher than it was)
            if self._arrivals:
                now = self._arrival(frame)
            else:
                now = self._now_wall() - self._wall0 if self._realtime else self._t
            for node in self.nodes.values():
                node.master_heartbeat_s = now
        elif f.RPDO1_BASE < fid <= f.RPDO1_BASE + 0x7F:
            self._on_rpdo(fid - f.RPDO1_BASE, data)
        elif f.SDO_RX_BASE < fid <= f.SDO_RX_BASE + 0x7F:
            cn = self.nodes.get(fid - f.SDO_RX_BASE)
            if cn is not None and cn.nmt is not f.NmtState.STOPPED:
                self._on_sdo(cn, data)
        else:
            _log.log(_TRACE, "ignoring frame 0x%03X", fid)

    def _foreign(self, reason: str) -> None:
        self.foreign_rejects[reason] = self.foreign_rejects.get(reason, 0) + 1

    def _sample_and_report(self, now: float) -> None:
        # the SYNC instant: the heartbeat consumer is checked before the drives sample
        self._check_consumers(now)
        super()._sample_and_report(now)

    def _check_consumers(self, now: float) -> None:
        if self._no_watchdog:
            return
        for d in self.drives:
            cn = self.nodes[d.node]
            limit = cn.consumer_s
            seen = cn.master_heartbeat_s
            if (
                limit > 0
                and seen is not None
                and d.state is DriveState.ENABLED
                and now - seen > limit + 1e-9
            ):
                _log.warning("drive %d: master heartbeat lost (%.3f s)", d.node, now - seen)
                d._fault(FaultBits.WATCHDOG, now)
        self._collect()

    def _abort_connection(self, d: ReferenceDrive) -> None:
        # CiA 402 abort connection option code: fault (the drive's safe stop)
        if d.state in (DriveState.ENABLED, DriveState.QUICK_STOP, DriveState.READY):
            d.on_estop(self._t)

    def _on_nmt(self, command: int, target: int) -> None:
        for node, cn in self.nodes.items():
            if target not in (0, node):
                continue
            d = self._by_node[node]
            if command == f.NmtCommand.START:
                cn.nmt = f.NmtState.OPERATIONAL
            elif command == f.NmtCommand.STOP:
                self._abort_connection(d)
                cn.nmt = f.NmtState.STOPPED
            elif command == f.NmtCommand.ENTER_PRE_OPERATIONAL:
                if cn.nmt is f.NmtState.OPERATIONAL:
                    self._abort_connection(d)
                cn.nmt = f.NmtState.PRE_OPERATIONAL
            elif command in (f.NmtCommand.RESET_NODE, f.NmtCommand.RESET_COMMUNICATION):
                if cn.nmt is f.NmtState.OPERATIONAL:
                    self._abort_connection(d)
                cn.nmt = f.NmtState.BOOT_UP
                cn.rpdos = 0
                cn.master_heartbeat_s = None
                d.send_heartbeat()  # the boot-up message, then pre-operational
            else:
                continue
        self._collect()

    def _on_rpdo(self, node: int, data: bytes) -> None:
        cn = self.nodes.get(node)
        if cn is None or cn.nmt is not f.NmtState.OPERATIONAL:
            return
        d = self._by_node[node]
        if len(data) != 4:
            d.on_reject("dlc", self._t)
            self._collect()
            return
        cw, torque = f.parse_rpdo1(data)
        self._apply_controlword(cn, d, cw, torque)

    def _apply_controlword(self, cn: Cia402Node, d: ReferenceDrive, cw: int, torque: int) -> None:
        command = f.command_of(cw, cn.controlword)
        cn.controlword = cw
        cn.target_raw = torque
        cn.rpdos += 1
        before = d.state
        d.on_command(
            TorqueSetpoint(d.node, torque * cn.scaling.nm_per_unit, command),
            cn.rpdos % 256,
            self._t,
        )
        if d.state is DriveState.READY:
            # switch on (0111) from ready to switch on; shutdown (0110) back from it
            if cw & 0x0F == f.CW_SWITCH_ON:
                cn.switched_on = True
            elif cw & 0x0F == f.CW_SHUTDOWN or before is not DriveState.READY:
                cn.switched_on = False
        else:
            cn.switched_on = False
        self._collect()

    # -- SDO server -----------------------------------------------------------------
    def _on_sdo(self, cn: Cia402Node, data: bytes) -> None:
        if len(data) != 8:
            self._foreign("dlc")
            return
        cmd, index, sub, payload = f.parse_sdo(data)
        ccs = cmd >> 5
        if ccs == 4:  # the client aborted: nothing is in progress on an expedited server
            return
        var = cn.var(index, sub)
        if isinstance(var, f.SdoAbort):
            self._queue(f.sdo_abort(cn.node, index, sub, int(var)))
            return
        if ccs == 2:
            self._upload(cn, var, index, sub)
        elif ccs == 1:
            value = f.expedited_data(cmd, payload)
            code: f.SdoAbort | None
            if value is None:
                code = f.SdoAbort.COMMAND_INVALID  # segmented: none of these objects needs it
            else:
                code = self._download(cn, var, index, sub, value)
            if code is None:
                self._queue(f.sdo_download_response(cn.node, index, sub))
            else:
                self._queue(f.sdo_abort(cn.node, index, sub, int(code)))
        else:
            self._queue(f.sdo_abort(cn.node, index, sub, int(f.SdoAbort.COMMAND_INVALID)))

    def _live(self, cn: Cia402Node, index: int, sub: int) -> Any:
        """The value of an object that reflects the drive (None: the stored one)."""
        d = self._by_node[cn.node]
        s = cn.scaling
        param = OBJECT_PARAMS.get((index, sub))
        if param is not None:
            return s.to_raw(param, d.read_param(param))
        if index == 0x6041:
            ramping = d.state is DriveState.FAULT and d.torque_nm != 0
            return f.statusword_of(d.state, switched_on=cn.switched_on, ramping=ramping)
        if index == 0x6064:
            return _clip(round(d.position_rad / s.rad_per_increment), _INT32)
        if index == 0x606C:
            return _clip(round(d.velocity_rad_s / s.rad_per_increment), _INT32)
        if index == 0x6077:
            return _clip(round(d.torque_nm / s.nm_per_unit), _INT16)
        if index == 0x6040:
            return cn.controlword
        if index == 0x6071:
            return cn.target_raw
        if index == 0x1001:
            return 0x01 if d.faults else 0
        if index == 0x603F:
            faults = d.faults
            return next((c for bit, c in EMCY_CODES.items() if bit & faults), 0)
        return None

    def _upload(self, cn: Cia402Node, var: Any, index: int, sub: int) -> None:
        if not var.readable:
            self._queue(f.sdo_abort(cn.node, index, sub, int(f.SdoAbort.UNSUPPORTED_ACCESS)))
            return
        value = self._live(cn, index, sub)
        if value is None:
            value = cn.values.get((index, sub), 0)
        raw = var.encode_raw(value)
        if len(raw) > 4:
            self._queue(f.sdo_abort(cn.node, index, sub, int(f.SdoAbort.UNSUPPORTED_ACCESS)))
            return
        self._queue(f.sdo_upload_response(cn.node, index, sub, raw))

    def _download(
        self, cn: Cia402Node, var: Any, index: int, sub: int, data: bytes
    ) -> f.SdoAbort | None:
        if not var.writable:
            return f.SdoAbort.WRITE_READ_ONLY
        if len(data) * 8 != len(var):
            return f.SdoAbort.LENGTH_MISMATCH
        value = int(var.decode_raw(data))
        if (var.min is not None and value < var.min) or (var.max is not None and value > var.max):
            return f.SdoAbort.VALUE_RANGE
        d = self._by_node[cn.node]
        key = (index, sub)
        param = OBJECT_PARAMS.get(key)
        if param is not None:
            # CANopen has no session to hold the settings for (no session start, no MAC:
            # AUTH-PARAM-01 does not apply): the drive takes a write whenever it is
            # DISABLED at zero torque, as the exo drives do before a session's first enable
            d.new_session()
            got = d.on_param(ParamRequest(d.node, param, True, cn.scaling.to_si(param, value), 0))
            if got.status is ParamStatus.READ_ONLY:
                return f.SdoAbort.DEVICE_STATE
            if got.status is not ParamStatus.OK:
                return f.SdoAbort.VALUE_RANGE
            if key == ENCODER_INCREMENTS:
                cn.scaling = Scaling(cn.scaling.rated_torque_mnm, value)
            return None
        if key in _FIXED and value != cn.values.get(key):
            return f.SdoAbort.VALUE_RANGE  # fixed mapping and ids
        if index == 0x6040:  # a controlword by SDO acts as one by RPDO
            if cn.nmt is not f.NmtState.OPERATIONAL:
                return f.SdoAbort.DEVICE_STATE
            self._apply_controlword(cn, d, value, cn.target_raw)
            return None
        if index == 0x6071:
            cn.target_raw = value
            return None
        if key == MODES_OF_OPERATION:
            cn.values[MODES_DISPLAY] = value
        cn.values[key] = value
        return None
