"""The test master: paced SYNCs, commands, parameters and raw frames on one bus.

It reuses :class:`~exo_hil.profiles.exo_master.DriveMaster` for the protocol and adds
what a conformance suite needs: its own pacing (SYNC every period, so lockstep and
realtime drives both work), a cycle index and a wall-clock stamp for every SYNC
(drive time is ``cycles · T`` on lockstep drives), parameter writes, raw frame
injection, a record of every heartbeat and emergency, and a monitor that audits
every status frame of the run against the torque and slew limits in force.
"""

from __future__ import annotations

import collections
import contextlib
import logging
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import can

from exo_hil.can.codec import Codec
from exo_hil.can.errors import EncodeError
from exo_hil.can.messages import (
    ControlWord,
    DriveState,
    DriveStatus,
    Emergency,
    Heartbeat,
    Param,
    ParamResponse,
    ParamStatus,
    StopReason,
)
from exo_hil.errors import ExoHilError, FrameError
from exo_hil.profiles import cia402_frames
from exo_hil.profiles.exo_master import DriveMaster

if TYPE_CHECKING:
    from exo_hil.profiles import DriveProfile

__all__ = ["Harness", "LimitMonitor", "Violation"]

log = logging.getLogger(__name__)

#: the node ids a CAN bus can address (CiA 301: 1..127)
_NODES = range(1, 128)


@dataclass(frozen=True)
class Violation:
    """One status frame above a limit."""

    cycle: int
    node: int
    what: str  #: "torque" or "slew"
    value: float
    limit: float


@dataclass
class LimitMonitor:
    """Audits every status: |u| <= torque limit, |Δu| <= slew steps allowed since the last.

    ``tol_nm`` absorbs the status frame's quantization (half its torque LSB).
    """

    step_nm: dict[int, float]
    limit_nm: dict[int, float]
    tol_nm: float
    statuses: int = 0
    worst_ratio_u: float = 0.0
    worst_ratio_du: float = 0.0
    max_abs_u: dict[int, float] = field(default_factory=dict)
    max_abs_du: dict[int, float] = field(default_factory=dict)
    max_abs_v: dict[int, float] = field(default_factory=dict)
    violations: list[Violation] = field(default_factory=list)
    _last: dict[int, tuple[int, float]] = field(default_factory=dict)

    def observe(self, cycle: int, statuses: Sequence[DriveStatus], steps: int) -> None:
        """Check one cycle's statuses; ``steps`` = slew steps the drive may take since the last."""
        for st in statuses:
            node, u = st.node, st.torque_nm
            self.statuses += 1
            lim = self.limit_nm.get(node, math.inf)
            au = abs(u)
            self.max_abs_v[node] = max(self.max_abs_v.get(node, 0.0), abs(st.velocity_rad_s))
            self.max_abs_u[node] = max(self.max_abs_u.get(node, 0.0), au)
            if lim > 0:
                self.worst_ratio_u = max(self.worst_ratio_u, au / lim)
            if au > lim + self.tol_nm:
                self.violations.append(Violation(cycle, node, "torque", u, lim))
            prev = self._last.get(node)
            if prev is not None and prev[0] == cycle - 1:
                du = abs(u - prev[1])
                step = self.step_nm.get(node, math.inf)
                self.max_abs_du[node] = max(self.max_abs_du.get(node, 0.0), du)
                if step > 0:
                    self.worst_ratio_du = max(self.worst_ratio_du, du / (steps * step))
                if du > steps * step + 2 * self.tol_nm:
                    self.violations.append(Violation(cycle, node, "slew", du, steps * step))
            self._last[node] = (cycle, u)


_SENT_KEPT = 2000


class _Tap(can.Listener):
    """Sees every frame the master sends or receives; keeps heartbeats and emergencies."""

    def __init__(self, codec: Codec, harness: Harness) -> None:
        self.codec = codec
        self.harness = harness
        self.heartbeats: list[tuple[int, float, Heartbeat]] = []
        self.emergencies: list[tuple[int, float, Emergency]] = []
        #: the master's own frames (the newest _SENT_KEPT), for the replay checks
        self.sent: collections.deque[can.Message] = collections.deque(maxlen=_SENT_KEPT)
        self.session_starts: list[can.Message] = []
        # session starts and in-session commands: the exo protocol's (another profile's
        # log codec has no session start; its commands are not replayed by any check)
        exo = isinstance(codec, Codec)
        self._start_ids = {codec.frame_id("SessionStart", n) for n in range(1, 9)} if exo else set()
        self._command_ids = set(codec.command_frame_ids) if exo else set()
        #: the frames the tap keeps (heartbeats, emergencies): their ids from the DBC, or
        #: for another profile's log codec the CANopen function codes (CiA 301) it uses
        self._report_ids = _report_ids(codec) if exo else _CANOPEN_REPORT_IDS
        #: the master's command frames since its latest session start
        self.session_commands: collections.deque[can.Message] = collections.deque(maxlen=_SENT_KEPT)

    def on_message_received(self, msg: can.Message) -> None:
        if not msg.is_rx:
            copy = can.Message(
                arbitration_id=msg.arbitration_id,
                is_extended_id=False,
                data=bytes(msg.data),
                is_fd=msg.is_fd,
                bitrate_switch=msg.bitrate_switch,
            )
            self.sent.append(copy)
            if msg.arbitration_id in self._start_ids:
                self.session_starts.append(copy)
                self.session_commands.clear()
            elif msg.arbitration_id in self._command_ids:
                self.session_commands.append(copy)
            return
        if msg.arbitration_id not in self._report_ids:
            return
        try:
            decoded = self.codec.decode(msg)
        except FrameError:
            return
        stamp = (self.harness.cycle, time.monotonic())
        if isinstance(decoded, Heartbeat):
            self.heartbeats.append((*stamp, decoded))
        elif isinstance(decoded, Emergency):
            self.emergencies.append((*stamp, decoded))


def _report_ids(codec: Codec) -> frozenset[int]:
    """The ids of every Heartbeat and Emergency message of ``codec``'s DBC."""
    ids = set()
    for kind in (Heartbeat, Emergency):
        for node in _NODES:
            with contextlib.suppress(EncodeError):
                ids.add(codec.frame_id(kind, node))
    return frozenset(ids)


_CANOPEN_REPORT_IDS = frozenset(
    base + node
    for base in (cia402_frames.HEARTBEAT_BASE, cia402_frames.EMCY_BASE)
    for node in _NODES
)


class Harness:
    """Test master for the drives ``nodes`` on ``bus``.

    Parameters
    ----------
    bus, codec, nodes
        The bus, the shared codec of its DBC, the drives under test.
    period_s
        SYNC period T (the configured control period).
    drive_clock
        ``"lockstep"``: the drives' time is exactly ``cycles · T`` (timing checks are
        exact); ``"realtime"``: wall-clock drives (hardware), measured with margins.
    pace
        Send SYNCs at the period (default); False sends them as fast as the drives
        answer (lockstep drives only).
    service
        In-process mode: lets a virtual exoskeleton in the same thread run.
    profile
        The drive profile when it is not ``exo``: its master speaks to the drives
        (parameters, heartbeats and emergencies through it; no E2E checks apply).
    reply_timeout_s
        Longest wait for the drives' answers to a session start.
    """

    def __init__(
        self,
        bus: can.BusABC,
        codec: Codec,
        nodes: Sequence[int],
        *,
        period_s: float,
        drive_clock: str = "lockstep",
        pace: bool = True,
        service: Callable[[], object] | None = None,
        status_timeout_s: float = 1.0,
        realtime_margin_s: float = 0.010,
        key: bytes | None = None,
        profile: DriveProfile | None = None,
        reply_timeout_s: float = 0.5,
    ) -> None:
        self.codec = codec
        self.nodes = tuple(nodes)
        self.period_s = period_s
        self.drive_clock = drive_clock
        self.pace = pace
        self.service = service
        self.status_timeout_s = status_timeout_s
        self.realtime_margin_s = realtime_margin_s
        self.cycle = 0
        self.sync_wall: list[float] = []
        #: a drive profile other than exo speaks to the drives (None: DriveMaster)
        self.profile = profile if profile is not None and profile.name != "exo" else None
        #: check id -> why it does not apply to the profile's drives
        self.not_applicable: dict[str, str] = (
            {} if self.profile is None else dict(self.profile.not_applicable)
        )
        self.master: Any
        if self.profile is None:
            self.tap = _Tap(codec, self)
            self.master = DriveMaster(
                bus,
                codec,
                self.nodes,
                listener=self.tap,
                service=service,
                key=key,
                reply_timeout_s=reply_timeout_s,
            )
            #: MACs are written and checked (a key, and a profile that carries them)
            self.authenticated = bool(self.master.sealer.enabled)
            status_lsb = _status_torque_lsb(codec, self.nodes[0])
        else:
            self.tap = _Tap(self.profile.log_codec({}), self)
            self.master = self.profile.master(bus, listener=self.tap, service=service)
            self.authenticated = False  # no MACs on the other profiles' frames
            status_lsb = self.profile.resolution(Param.TORQUE_LIMIT_NM)
        self._param_ctr = 0
        self._next_s = 0.0
        self.last: list[DriveStatus] = []
        self.monitor = LimitMonitor({}, {}, tol_nm=status_lsb / 2 + 1e-9)
        self._last_sync_s = 0.0

    @property
    def realtime(self) -> bool:
        """True for wall-clock drives (timing measured with margins)."""
        return self.drive_clock == "realtime"

    # ------------------------------------------------------------------ cycles
    def _wait_slot(self) -> None:
        now = time.monotonic()
        if not self.pace:
            return
        if self._next_s == 0.0 or now - self._next_s > 5 * self.period_s:
            self._next_s = now  # first cycle, or far behind: do not burst to catch up
        while True:
            remaining = self._next_s - time.monotonic()
            if remaining <= 0:
                break
            if self.service is not None:
                self.service()
            time.sleep(min(remaining, 0.0005))
        self._next_s += self.period_s

    def step(
        self,
        torques: float | Sequence[float] | None,
        control: ControlWord | Sequence[ControlWord] | None,
    ) -> list[DriveStatus]:
        """One cycle: the command (unless ``control`` is None), then SYNC; the statuses."""
        self._wait_slot()
        m = self.master
        wall = time.monotonic()
        if control is None:
            m.send_sync()
        else:
            tau = (
                [float(torques or 0.0)] * len(self.nodes)
                if not isinstance(torques, Sequence)
                else [float(t) for t in torques]
            )
            m.send_torques(tau, control, then_sync=True)
        self.sync_wall.append(wall)
        self.cycle += 1
        statuses: list[DriveStatus] = m.collect_statuses(self.status_timeout_s)
        steps = self.slew_steps(wall - self._last_sync_s) if self.realtime else 1
        self._last_sync_s = wall
        self.monitor.observe(self.cycle, statuses, steps)
        self.last = statuses
        return statuses

    def slew_steps(self, gap_s: float) -> int:
        """The rate steps a wall-clock drive may take between two SYNCs ``gap_s`` apart:
        one per period that passed, rounded, plus one for where in its period the drive
        sampled. Not the timing margin: 10 ms of it would allow 12 steps a cycle, and a
        drive without a slew clamp would pass."""
        return max(1, math.floor(gap_s / self.period_s + 0.5)) + 1

    def run(
        self,
        cycles: int,
        torques: float | Sequence[float] | None,
        control: ControlWord | Sequence[ControlWord] | None,
    ) -> list[list[DriveStatus]]:
        """``cycles`` identical steps; every cycle's statuses."""
        return [self.step(torques, control) for _ in range(cycles)]

    def drive_time_s(self, since_cycle: int, until_cycle: int) -> float:
        """Time between two cycles: drive time (lockstep) or SYNC wall time (realtime)."""
        if not self.realtime:
            return (until_cycle - since_cycle) * self.period_s
        return self.sync_wall[until_cycle - 1] - self.sync_wall[since_cycle - 1]

    def elapsed_since(self, wall_s: float, until_cycle: int) -> float:
        """Wall time from ``wall_s`` to the SYNC of ``until_cycle`` (realtime measurements)."""
        return self.sync_wall[until_cycle - 1] - wall_s

    # ------------------------------------------------------------------ frames
    def inject(self, frames: Sequence[can.Message]) -> None:
        """Put raw frames on the bus (in order) as the master."""
        for f in frames:
            self.master.bus.send(f)
        if self.service is not None:
            self.service()

    def estop(self) -> float:
        """Broadcast the e-stop; the wall time it was sent."""
        wall = time.monotonic()
        self.master.send_estop(StopReason.TEST)
        return wall

    @property
    def next_command_counter(self) -> int:
        """The alive counter the master's next torque command will carry."""
        return int(self.master.last_command_counter + 1) % self.codec.counter_modulus

    def command_frames(
        self, torques: Sequence[float], control: ControlWord, counter: int | None = None
    ) -> list[can.Message]:
        """Torque command frame(s) for the nodes under test (not sent): the master's
        next authenticated one(s), or with ``counter`` unauthenticated (MAC 0) ones
        carrying that alive counter."""
        from exo_hil.can.messages import TorqueCommand, TorqueSetpoint

        if counter is None:
            master: DriveMaster = self.master  # the exo profile's (E2E, MAC checks)
            return master.command_frames(torques, control)
        sps = tuple(
            TorqueSetpoint(n, float(t), control) for n, t in zip(self.nodes, torques, strict=True)
        )
        return self.codec.encode(TorqueCommand(counter=counter, setpoints=sps))

    # -------------------------------------------------------------- parameters
    def param_request(
        self, node: int, param: Param, write: bool = False, value: float = 0.0
    ) -> can.Message:
        """The master's next authenticated ParamRequest frame for ``node`` (not sent)."""
        master: DriveMaster = self.master  # the exo profile's
        return master.param_frame(node, param, write, value)

    def _exchange(
        self, node: int, param: Param, write: bool, value: float, timeout_s: float
    ) -> ParamResponse | None:
        key = (node, param)
        m = self.master
        m.param_responses.pop(key, None)
        self.inject([self.param_request(node, param, write, value)])
        deadline = time.monotonic() + timeout_s
        while key not in m.param_responses and time.monotonic() < deadline:
            if self.service is not None:
                self.service()
                m.poll(0.0)
            else:
                m.poll(0.002)
        response: ParamResponse | None = m.param_responses.get(key)
        return response

    def resolution(self, param: Param) -> float:
        """The step of ``param`` on the bus (0: exact up to float32)."""
        return 0.0 if self.profile is None else self.profile.resolution(param)

    def read(self, node: int, param: Param, timeout_s: float = 1.0) -> float | None:
        """A parameter's value; None when the drive does not know it or does not answer."""
        if self.profile is not None:
            try:
                return float(self.master.read_param(node, param, timeout_s))
            except ExoHilError:
                return None
        resp = self._exchange(node, param, False, 0.0, timeout_s)
        if resp is None or resp.status is not ParamStatus.OK:
            return None
        return resp.value

    def write(self, node: int, param: Param, value: float, timeout_s: float = 1.0) -> bool:
        """Write a parameter (drives accept writes only when DISABLED at zero torque, and
        not after they were enabled in the session: then a new session is started, as a
        master reconfiguring its drives does, and the write tried once more)."""
        if self.profile is not None:
            return bool(self.master.write_param(node, param, value, timeout_s))
        resp = self._exchange(node, param, True, value, timeout_s)
        locked = resp is not None and resp.status is ParamStatus.READ_ONLY
        if locked and all(s.state is DriveState.DISABLED for s in self.last):
            self.new_session()
            resp = self._exchange(node, param, True, value, timeout_s)
        return resp is not None and resp.status is ParamStatus.OK

    def new_session(self, timeout_s: float = 5.0) -> int:
        """Start a new session with the drives (they must be DISABLED or in FAULT); the
        exo profile's only (the others have no session start)."""
        if self.profile is not None:
            raise ExoHilError(
                f"a session start: expected the exo profile, got {self.profile.name} "
                "(no authentication)"
            )
        master: DriveMaster = self.master
        return master.start_session(timeout_s, max(self.period_s, 0.01))

    def recover(self, max_cycles: int = 300) -> list[int]:
        """Bring every drive to DISABLED at zero torque (resetting faults); nodes that won't."""
        zero_for = 0
        for _ in range(max_cycles):
            words = [
                ControlWord.FAULT_RESET if s.state is DriveState.FAULT else ControlWord.DISABLE
                for s in (self.last or [])
            ] or [ControlWord.DISABLE] * len(self.nodes)
            statuses = self.step(0.0, words)
            ok = all(s.state is DriveState.DISABLED and s.torque_nm == 0.0 for s in statuses)
            zero_for = zero_for + 1 if ok else 0
            if zero_for >= 3:  # the slew base is zero too: parameter writes are accepted
                return []
        return [s.node for s in self.last if s.state is not DriveState.DISABLED or s.torque_nm]


def _status_torque_lsb(codec: Codec, node: int) -> float:
    try:
        msg = codec.database.get_message_by_frame_id(codec.frame_id(DriveStatus, node))
        return float(msg.get_signal_by_name("Torque").scale)
    except Exception:  # a DBC without the signal: no quantization allowance
        return 0.0
