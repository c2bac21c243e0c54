"""The drive master of the ``cia402`` profile: CANopen CiA 301 / CiA 402 on classic CAN.

It offers the session what :class:`~exo_hil.profiles.exo_master.DriveMaster` offers
(SYNC, torque commands with the reduced control words, statuses, parameter reads,
the e-stop), spoken as CANopen (:mod:`exo_hil.profiles.cia402_frames`):

- **bring-up** (:meth:`Cia402Master.wait_for_drives`): NMT reset communication to
  each node, wait for its boot-up message; by SDO read the rated torque 0x6076 and
  the encoder resolution 0x608F (they must match the EDS the DBC was generated
  from), write the mode 0x6060 = 10 (cyclic synchronous torque) and the
  communication cycle period 0x1006, read back the mode display 0x6061 and the
  heartbeat consumer time 0x1016 (refused when the drive does not watch the
  master's heartbeat, or watches it more loosely than three heartbeat periods);
  NMT start; wait for every drive's TPDOs after a SYNC.
- **cyclic exchange**: SYNC, then TPDO1 (statusword, position, torque) and TPDO2
  (velocity) of every drive; RPDO1 (controlword, target torque) per drive. The
  master's own heartbeat (node 0x7F) goes out every heartbeat period, counted in
  SYNCs.
- **parameters** (:meth:`Cia402Master.read_param`) by SDO upload of the objects of
  :data:`~exo_hil.profiles.cia402_od.PARAM_OBJECTS`, converted to SI units.
- **faults**: EMCY frames (logged, their fault bits kept for the statuses); the
  statusword's fault states.
- **e-stop** (:meth:`Cia402Master.send_estop`): NMT stop to every node (CiA 402
  abort connection: the drives' fault reaction), then NMT start so that the TPDOs
  show the drives carrying it out.

CANopen has no CRC or alive counter on its PDOs: a frame of the wrong length is
counted as rejected (and dropped); nothing protects against a corrupted or
repeated frame. The bus must be isolated (see ``docs/drives.md``).
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable, Mapping, Sequence
from types import MappingProxyType
from typing import Any, ClassVar

import can

from exo_hil.can.errors import DlcError
from exo_hil.can.messages import (
    ControlWord,
    DriveState,
    DriveStatus,
    Emergency,
    FaultBits,
    Heartbeat,
    Param,
    StopReason,
)
from exo_hil.errors import (
    DriveSettingsError,
    HeartbeatTimeoutError,
    ParamTimeoutError,
    SessionError,
)
from exo_hil.profiles import cia402_frames as f
from exo_hil.profiles.cia402_od import (
    CONSUMER_HEARTBEAT,
    CYCLE_PERIOD,
    ENCODER_INCREMENTS,
    MODES_DISPLAY,
    MODES_OF_OPERATION,
    MOTOR_REVOLUTIONS,
    OPTIONAL_PARAMS,
    PARAM_OBJECTS,
    RATED_TORQUE,
    Scaling,
    load_od,
)
from exo_hil.profiles.polling import MasterCounters, PollingMaster

log = logging.getLogger(__name__)

_INT16 = (-(1 << 15), (1 << 15) - 1)
#: the longest heartbeat consumer time accepted, in heartbeat periods of the master
CONSUMER_PERIODS = 3.0
#: the session's checks CANopen cannot support, and why (docs/drives.md)
UNSUPPORTED_CHECKS: Mapping[str, str] = MappingProxyType(
    {
        "bus watch": "CANopen frames carry no counter, CRC or MAC: another master's or a "
        "forger's frames look like this master's and the drives' own (isolate the bus)",
        "command echo": "the TPDOs do not say which RPDO the drive applied",
        "settings digests": "no CiA 402 object reports a settings digest: the limits are "
        "checked once, by SDO, before the drives are enabled",
    }
)


class SdoAbortError(SessionError):
    """A drive aborted an SDO transfer."""

    def __init__(self, node: int, index: int, sub: int, code: int, what: str) -> None:
        super().__init__(
            f"drive {node} aborted the SDO {what} of 0x{index:04X} sub {sub}: code 0x{code:08X}"
        )
        self.code = code


class Cia402Master(PollingMaster):
    """CiA 402 master for the drives ``node_ids`` on ``bus`` (see the module docstring).

    The session checks this master cannot support (``unsupported_checks``, see
    :data:`exo_hil.runtime.session.MASTER_CHECKS`) are named with the reason.

    Parameters
    ----------
    bus
        Any python-can bus (classic CAN).
    node_ids
        The drives, in joint order.
    period_s
        The SYNC period (written to 0x1006).
    heartbeat_period_s
        The master's heartbeat period (the drives' consumer time must cover it).
    eds
        The EDS the drives are described by (and the DBC generated from).
    listener, service, monotonic
        As for :class:`~exo_hil.profiles.exo_master.DriveMaster`.
    """

    unsupported_checks: ClassVar[Mapping[str, str]] = UNSUPPORTED_CHECKS

    def __init__(
        self,
        bus: can.BusABC,
        node_ids: Sequence[int],
        *,
        period_s: float,
        heartbeat_period_s: float,
        eds: str = "cia402.eds",
        listener: can.Listener | None = None,
        service: Callable[[], object] | None = None,
        monotonic: Callable[[], float] = time.monotonic,
        sdo_timeout_s: float = 0.5,
    ) -> None:
        self.bus = bus
        #: the longest wait for an SDO answer during the bring-up
        self.sdo_timeout_s = sdo_timeout_s
        self.node_ids = tuple(node_ids)
        self._index = {node: i for i, node in enumerate(self.node_ids)}
        self.period_s = period_s
        self.heartbeat_period_s = heartbeat_period_s
        self.listener = listener
        self.service = service
        self._now = monotonic
        self.od = {node: load_od(node, eds) for node in self.node_ids}
        od = self.od[self.node_ids[0]]
        #: the scaling the EDS (and so the DBC) assumes; every drive must match it
        self.expected = Scaling(
            int(od[RATED_TORQUE[0]].default), int(od[ENCODER_INCREMENTS[0]][1].default)
        )
        self.scaling = {node: self.expected for node in self.node_ids}
        self.counters = MasterCounters()
        self.statuses: list[DriveStatus | None] = [None] * len(self.node_ids)
        self.heartbeats: dict[int, Heartbeat] = {}
        self.nmt: dict[int, f.NmtState] = {}
        self.booted: set[int] = set()
        self._tpdo1: dict[int, tuple[int, int, int]] = {}
        self._tpdo2: dict[int, int] = {}
        self._faults: dict[int, FaultBits] = {}
        self._sdo: dict[int, tuple[int, int, int, bytes]] = {}
        self._rpdos = dict.fromkeys(self.node_ids, 0)
        self._syncs = 0
        self._hb_every = max(1, round(heartbeat_period_s / period_s))
        self.last_command_counter = 0
        self.interrupted = False
        self._send_batch: Callable[[list[can.Message]], None] | None = getattr(
            bus, "send_batch", None
        )
        self._ids = set()
        for node in self.node_ids:
            self._ids |= {
                f.HEARTBEAT_BASE + node,
                f.TPDO1_BASE + node,
                f.TPDO2_BASE + node,
                f.EMCY_BASE + node,
                f.SDO_TX_BASE + node,
            }

    # ------------------------------------------------------------------ sending
    def _sync_frames(self) -> list[can.Message]:
        frames = [f.sync()]
        if self._syncs % self._hb_every == 0:
            frames.append(f.heartbeat(f.MASTER_NODE_ID, f.NmtState.OPERATIONAL))
        self._syncs += 1
        return frames

    def send_sync(self) -> None:
        """Start a cycle: every drive samples, answers with its TPDOs, applies its RPDO."""
        self._send_frames(self._sync_frames())

    def send_torques(
        self,
        torques_nm: Sequence[float],
        control: ControlWord | Sequence[ControlWord],
        *,
        then_sync: bool = False,
    ) -> int:
        """One RPDO1 per drive (controlword, target torque); return the command count."""
        controls = ControlWord.per_drive(control, len(self.node_ids))
        frames = []
        for node, tau, ctl in zip(self.node_ids, torques_nm, controls, strict=True):
            raw = self.scaling[node].per_mille(float(tau))
            raw = min(max(raw, _INT16[0]), _INT16[1])
            frames.append(f.rpdo1(node, f.CONTROLWORD[ctl], raw))
            self._rpdos[node] += 1
        if then_sync:
            frames += self._sync_frames()
        self._send_frames(frames)
        self.last_command_counter = self._rpdos[self.node_ids[0]] % 256
        return self.last_command_counter

    def send_estop(self, reason: StopReason) -> None:
        """NMT stop to every node (their abort-connection fault reaction: the safe stop),
        then NMT start, so that their TPDOs show the stop being carried out."""
        log.warning("NMT stop to every node (%s)", reason.name)
        self._send_frames([f.nmt(f.NmtCommand.STOP, 0), f.nmt(f.NmtCommand.START, 0)])

    def send_nmt(self, command: f.NmtCommand, node: int) -> None:
        """An NMT command to one node (0: every node)."""
        self._send_frames([f.nmt(command, node)])

    # ---------------------------------------------------------------- receiving
    def _reject(self, fid: int, got: int, want: int) -> None:
        self.counters.reject(DlcError(f"frame 0x{fid:03X}: {got} bytes, expected {want}"))

    def _handle(self, frame: can.Message) -> None:
        fid = frame.arbitration_id
        if frame.is_error_frame or frame.is_extended_id or fid not in self._ids:
            return
        if self.listener is not None:
            frame.is_rx = True
            self.listener.on_message_received(frame)
        self.counters.frames_received += 1
        data = bytes(frame.data)
        base, node = fid & 0x780, fid & 0x7F
        if base == f.HEARTBEAT_BASE:
            if len(data) != 1:
                self._reject(fid, len(data), 1)
                return
            try:
                state = f.NmtState(data[0])
            except ValueError:
                self._reject(fid, len(data), 1)
                return
            self.nmt[node] = state
            if state is f.NmtState.BOOT_UP:
                self.booted.add(node)
            self.heartbeats[node] = Heartbeat(node, DriveState.DISABLED, 0, 0)
        elif base == f.TPDO1_BASE:
            if len(data) != 8:
                self._reject(fid, len(data), 8)
                return
            self._tpdo1[node] = f.parse_tpdo1(data)
            self._complete(node)
        elif base == f.TPDO2_BASE:
            if len(data) != 4:
                self._reject(fid, len(data), 4)
                return
            self._tpdo2[node] = f.parse_tpdo2(data)
            self._complete(node)
        elif base == f.EMCY_BASE:
            if len(data) != 8:
                self._reject(fid, len(data), 8)
                return
            code, register, vendor = f.parse_emcy(data)
            faults = FaultBits(vendor[0]) if vendor[0] else FaultBits.INTERNAL
            if code == 0:  # error reset / no error
                self._faults.pop(node, None)
                return
            self._faults[node] = faults
            self.counters.emergencies.append(Emergency(node, faults, DriveState.FAULT, code, 0))
            log.warning(
                "drive %d emergency: error code 0x%04X, register 0x%02X, faults %s",
                node,
                code,
                register,
                faults.name or int(faults),
            )
        elif base == f.SDO_TX_BASE:
            if len(data) != 8:
                self._reject(fid, len(data), 8)
                return
            self._sdo[node] = f.parse_sdo(data)
            return
        self.counters.consecutive_rejects = 0

    def _complete(self, node: int) -> None:
        one, two = self._tpdo1.get(node), self._tpdo2.get(node)
        i = self._index.get(node)
        if one is None or two is None or i is None:
            return
        sw, pos, torque = one
        s = self.scaling[node]
        state = f.state_of(sw)
        faults = (
            self._faults.get(node, FaultBits.NONE) if state is DriveState.FAULT else FaultBits.NONE
        )
        if state is DriveState.FAULT and not faults:
            faults = FaultBits.INTERNAL
        self.statuses[i] = DriveStatus(
            node,
            pos * s.rad_per_increment,
            two * s.rad_per_increment,
            s.torque_nm(torque),
            state,
            faults,
            self._rpdos[node] % 256,
            0,
        )

    def collect_statuses(self, timeout_s: float) -> list[DriveStatus]:
        """Wait for this cycle's TPDOs of every drive (call after :meth:`send_sync`)."""
        self.statuses = [None] * len(self.node_ids)
        self._tpdo1.clear()
        self._tpdo2.clear()
        return self._await_statuses(timeout_s, "TPDOs", " of SYNC")

    # ------------------------------------------------------------------ SDO
    def _sdo_exchange(
        self, request: can.Message, node: int, index: int, sub: int, timeout_s: float, what: str
    ) -> tuple[int, bytes]:
        self._sdo.pop(node, None)
        self._send_frames([request])

        def answered() -> bool:
            got = self._sdo.get(node)
            return got is not None and got[1:3] == (index, sub)

        if not self._wait(answered, timeout_s, abortable=True):
            raise ParamTimeoutError(
                f"drive {node} did not answer the SDO {what} of 0x{index:04X} sub {sub} "
                f"within {timeout_s:g} s"
            )
        cmd, _, _, payload = self._sdo.pop(node)
        if cmd == 0x80:
            raise SdoAbortError(node, index, sub, int.from_bytes(payload, "little"), what)
        return cmd, payload

    def sdo_read(self, node: int, index: int, sub: int = 0, timeout_s: float = 0.5) -> int:
        """Upload one integer object (expedited), decoded by its EDS data type."""
        cmd, payload = self._sdo_exchange(
            f.sdo_upload_request(node, index, sub), node, index, sub, timeout_s, "upload"
        )
        data = f.expedited_data(cmd, payload)
        if cmd >> 5 != 2 or data is None:
            raise SessionError(
                f"drive {node}: SDO upload of 0x{index:04X} sub {sub} answered with command "
                f"0x{cmd:02X}, expected an expedited upload response"
            )
        return int(self._var(node, index, sub).decode_raw(data))

    def sdo_write(
        self, node: int, index: int, sub: int, value: int, timeout_s: float = 0.5
    ) -> None:
        """Download one integer object (expedited), encoded by its EDS data type."""
        data = self._var(node, index, sub).encode_raw(value)
        cmd, _ = self._sdo_exchange(
            f.sdo_download_request(node, index, sub, data), node, index, sub, timeout_s, "download"
        )
        if cmd != 0x60:
            raise SessionError(
                f"drive {node}: SDO download of 0x{index:04X} sub {sub} answered with command "
                f"0x{cmd:02X}, expected 0x60"
            )

    def _var(self, node: int, index: int, sub: int) -> Any:
        obj = self.od[node][index]
        return obj if sub == 0 and not hasattr(obj, "subindices") else obj[sub]

    def read_param(self, node: int, param: Param, timeout_s: float = 0.5) -> float:
        """One drive parameter in SI units (SDO upload of its CiA 402 object)."""
        index, sub = PARAM_OBJECTS[param]
        try:
            raw = self.sdo_read(node, index, sub, timeout_s)
        except SdoAbortError as err:
            if param in OPTIONAL_PARAMS and err.code == f.SdoAbort.OBJECT_MISSING:
                return 0.0  # a drive without the manufacturer object has no defect switch
            raise
        return self.scaling[node].to_si(param, raw)

    def write_param(self, node: int, param: Param, value: float, timeout_s: float = 0.5) -> bool:
        """Write one drive parameter (SDO download of its object, rounded to the tighter
        side); False when the drive refuses it or does not answer."""
        index, sub = PARAM_OBJECTS[param]
        try:
            self.sdo_write(node, index, sub, self.scaling[node].to_raw(param, value), timeout_s)
        except (SdoAbortError, ParamTimeoutError) as err:
            log.info("drive %d: %s not written: %s", node, param.name, err)
            return False
        return True

    # ------------------------------------------------------------------ phases
    def wait_for_drives(self, timeout_s: float, sync_period_s: float) -> None:
        """Bring every drive up (see the module docstring) and into NMT operational."""
        deadline = self._now() + timeout_s
        self.booted.clear()
        for node in self.node_ids:
            self.send_nmt(f.NmtCommand.RESET_COMMUNICATION, node)
        if not self._wait(lambda: self.booted >= set(self.node_ids), timeout_s, abortable=True):
            missing = sorted(set(self.node_ids) - self.booted)
            raise HeartbeatTimeoutError(
                f"drive(s) {missing} sent no boot-up message within {timeout_s:g} s of an NMT "
                f"reset communication (expected CANopen nodes {list(self.node_ids)})"
            )
        t = self.sdo_timeout_s
        for node in self.node_ids:
            rated = self.sdo_read(node, *RATED_TORQUE, t)
            increments = self.sdo_read(node, *ENCODER_INCREMENTS, t)
            revolutions = self.sdo_read(node, *MOTOR_REVOLUTIONS, t)
            got = Scaling(rated, increments // max(revolutions, 1))
            if got != self.expected or increments % max(revolutions, 1):
                raise DriveSettingsError(
                    f"drive {node}: rated torque {rated} mN·m, {increments} increments per "
                    f"{revolutions} revolution(s); the EDS (and its DBC) say "
                    f"{self.expected.rated_torque_mnm} mN·m, "
                    f"{self.expected.increments_per_rev} per revolution: refusing to start"
                )
            self.sdo_write(node, *MODES_OF_OPERATION, f.MODE_CST, t)
            mode = self.sdo_read(node, *MODES_DISPLAY, t)
            if mode != f.MODE_CST:
                raise DriveSettingsError(
                    f"drive {node} runs mode {mode} (0x6061), expected {f.MODE_CST} (cyclic "
                    f"synchronous torque): refusing to start"
                )
            self.sdo_write(node, *CYCLE_PERIOD, round(self.period_s * 1e6), t)
            entry = self.sdo_read(node, *CONSUMER_HEARTBEAT, t)
            watched, consumer_s = (entry >> 16) & 0x7F, (entry & 0xFFFF) * 1e-3
            allowed = CONSUMER_PERIODS * self.heartbeat_period_s
            if watched != f.MASTER_NODE_ID or consumer_s <= 0 or consumer_s > allowed + 1e-9:
                raise DriveSettingsError(
                    f"drive {node} heartbeat consumer (0x1016 sub 1) watches node {watched} "
                    f"for {consumer_s:g} s; expected node {f.MASTER_NODE_ID} (the master) "
                    f"within 0 < t ≤ {allowed:g} s: refusing to start"
                )
        for node in self.node_ids:
            self.send_nmt(f.NmtCommand.START, node)
        while True:
            self.statuses = [None] * len(self.node_ids)
            self._tpdo1.clear()
            self._tpdo2.clear()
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
                    f"drive(s) {missing} sent no TPDOs after NMT start and SYNC within "
                    f"{timeout_s:g} s"
                )

    def status_lsb(self, node: int, signal: str) -> float:
        """The resolution of the TPDOs' ``signal``: per mille of the rated torque, one
        encoder increment (per second)."""
        s = self.scaling[node]
        if signal == "Torque":
            return s.nm_per_unit
        if signal in ("Position", "Velocity"):
            return s.rad_per_increment
        raise ValueError(f"status signal: expected Torque, Position or Velocity, got {signal!r}")
