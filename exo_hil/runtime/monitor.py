"""What the session checks of the bus: the drives' own reports, and other senders.

Two watchers, both fed by the session (:mod:`exo_hil.runtime.session`) and pure of I/O:

- :class:`ReportCheck` holds every status a drive sends while it says it is ENABLED
  against the configured limits, every cycle: the applied torque inside
  ``[limits] torque_min_nm..torque_max_nm``, the step of the applied torque at most
  the rate limit times the control periods that passed (one step a period, as
  ``exo-hil report``'s audit allows), the position inside the drives' range of
  motion (where the drives check it) and the speed under their over-speed limit.
  A drive that reports otherwise is broken or its limits were changed: the session
  stops (:class:`~exo_hil.errors.DriveReportError`).
- :class:`BusWatch` sees the frames of the bus that are not the drives' ordinary
  traffic. The master opens its bus without ``receive_own_messages``, and both
  SocketCAN and exovcan deliver a socket's frames to every *other* socket only: so a
  frame of an id only the master sends (SYNC, torque command, parameter request,
  e-stop) that arrives at the master's socket was sent by someone else. One that
  passes the E2E checks (a frame the drives would take) is a second sender: a SYNC
  means a second drive master (:class:`~exo_hil.errors.SecondMasterError`), any other
  a forger (:class:`~exo_hil.errors.ForeignSenderError`). One that fails them (a
  fuzzer's, a broken node's) is logged and counted, as the drives reject it too. A
  drive frame that
  fails the E2E counter check as a repeat with other data than the accepted frame of
  that counter, or as a counter *behind* the accepted one, is a second sender of that
  drive's id too (a byte-identical repeat is a duplicated frame; a jump ahead is lost
  frames). A status echoing a command counter the master has not sent recently means
  the drive took someone else's command (:class:`~exo_hil.errors.CommandEchoError`).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import can

from exo_hil.can.codec import Codec
from exo_hil.can.errors import RepeatedCounterError, StaleCounterError
from exo_hil.can.messages import DriveState, DriveStatus
from exo_hil.config.limits import config_limits
from exo_hil.config.schema import Config
from exo_hil.errors import (
    CommandEchoError,
    DriveReportError,
    ForeignSenderError,
    FrameError,
    SecondMasterError,
    SessionError,
)
from exo_hil.profiles import status_lsb

#: how long a session listens, silent, for another drive master before it starts
LISTEN_S = 0.1

#: statuses 1.25 periods apart are still one period apart (as the report's audit rounds)
_SLACK_PERIODS = 0.25


def range_checked(cfg: Config) -> bool:
    """Whether the drives check the range of motion (``drives.range_check``: ``on``, or
    ``auto`` with the realistic plant; the paper's joints are continuous)."""
    mode = cfg.drives.range_check
    return mode == "on" or (mode == "auto" and cfg.plant.model == "realistic")


class ReportCheck:
    """Holds the statuses of enabled drives against the configured limits (per cycle).

    Tolerances are one resolution step of each status signal (its DBC scale, or
    ``lsb(node, signal)`` of the drive profile's master): a value on the limit may be
    reported one step beyond it by the rounding.
    """

    def __init__(self, cfg: Config, lsb: Codec | Callable[[int, str], float]) -> None:
        resolution: Callable[[int, str], float]
        if isinstance(lsb, Codec):
            codec = lsb

            def resolution(node: int, signal: str) -> float:
                return status_lsb(codec, node, signal)

        else:
            resolution = lsb
        self.cfg = cfg
        nodes = cfg.robot.node_ids
        self._joints = cfg.robot.joints
        self._nodes = nodes
        self._period_ns = cfg.timing.period_s * 1e9
        lim = cfg.limits
        step = config_limits(cfg).du_bound
        drv = cfg.drives
        self._range = range_checked(cfg)
        #: per joint, the limits as the loop compares them (tolerance folded in):
        #: (u low, u high, step per period, torque tolerance, q low, q high, |q̇| max)
        self._rows: list[tuple[float, float, float, float, float, float, float]] = []
        for i, node in enumerate(nodes):
            tol_u = resolution(node, "Torque")
            tol_q = resolution(node, "Position")
            self._rows.append(
                (
                    lim.torque_min_nm[i] - tol_u,
                    lim.torque_max_nm[i] + tol_u,
                    step[i],
                    tol_u,
                    drv.position_min_rad[i] - tol_q,
                    drv.position_max_rad[i] + tol_q,
                    drv.velocity_limit_rad_s[i] + resolution(node, "Velocity"),
                )
            )
        #: each drive's applied torque in its last enabled status (None: none yet)
        self._last: list[float | None] = [None] * len(nodes)
        self._t_prev: int | None = None
        #: the violations found (the first stops the session; all are kept)
        self.violations: list[str] = []

    def check(self, statuses: Sequence[DriveStatus], t_ns: int) -> None:
        """Check this cycle's ``statuses`` (joint order) taken at log time ``t_ns``;
        :class:`DriveReportError` naming the first violation."""
        prev_t, self._t_prev = self._t_prev, t_ns
        periods = 1.0
        if prev_t is not None and t_ns - prev_t > self._period_ns * (1.0 + _SLACK_PERIODS):
            periods = float(math.ceil((t_ns - prev_t) / self._period_ns - _SLACK_PERIODS))
        enabled = DriveState.ENABLED
        last, rows, ranged = self._last, self._rows, self._range
        for i, st in enumerate(statuses):
            if st.state is not enabled:
                last[i] = None
                continue
            lo, hi, step, tol, q_lo, q_hi, v_max = rows[i]
            u = st.torque_nm
            if u < lo or u > hi:
                self._fail(
                    i,
                    f"applied torque {u:+.3f} N·m, outside the limits "
                    f"[{lo + tol:g}, {hi - tol:g}] N·m",
                )
            before = last[i]
            if before is not None and abs(u - before) > step * periods + tol:
                self._fail(
                    i,
                    f"applied torque stepped by {abs(u - before):.4f} N·m in {periods:g} "
                    f"period(s), more than the rate limit allows ({step * periods:.4f} N·m)",
                )
            last[i] = u
            q = st.position_rad
            if ranged and (q < q_lo or q > q_hi):
                d = self.cfg.drives
                self._fail(
                    i,
                    f"position {q:+.4f} rad, outside the range of motion "
                    f"[{d.position_min_rad[i]:g}, {d.position_max_rad[i]:g}] rad",
                )
            v = st.velocity_rad_s
            if v > v_max or v < -v_max:
                limit = self.cfg.drives.velocity_limit_rad_s[i]
                self._fail(i, f"speed {abs(v):.3f} rad/s, over the limit {limit:g} rad/s")

    def _fail(self, i: int, what: str) -> None:
        text = (
            f"drive {self._nodes[i]} ({self._joints[i]}) reports {what} while ENABLED: "
            "the drive does not keep its limits"
        )
        self.violations.append(text)
        raise DriveReportError(text)


@dataclass
class Incident:
    """Frames of one kind from another sender."""

    error: type[SessionError]
    what: str  #: e.g. "Sync (id 0x080)"
    count: int = 0


@dataclass
class BusWatch:
    """Notes frames from other senders as the master hands them over; the session asks
    :meth:`check` every cycle and stops on the first incident.

    Parameters
    ----------
    codec
        The bus's codec: which ids the master sends, and their names.
    channel
        The bus's name, for the messages.
    """

    codec: Codec
    channel: str = ""
    incidents: dict[int, Incident] = field(default_factory=dict)
    #: frames of ids the DBC does not know (logged, counted; not the master's)
    unknown_frames: int = 0
    #: frames of the master's ids from another sender that fail the E2E checks
    malformed_frames: int = 0
    foreign_frames: int = 0

    def __post_init__(self) -> None:
        by_id = self.codec.database
        self._master_ids = {
            m.frame_id: m.name for m in by_id.messages if "Master" in (m.senders or [])
        }
        self._sync_ids = {fid for fid, name in self._master_ids.items() if name == "Sync"}
        self._drive_ids = self.codec.drive_frame_ids
        self._names = {m.frame_id: m.name for m in by_id.messages}
        #: last accepted payload per drive frame id (for telling repeats from forgeries)
        self.accepted: dict[int, bytes | bytearray] = {}

    # -------------------------------------------------------------- what the master hands
    def foreign(self, frame: can.Message) -> bool:
        """A received frame that is not a drive's (the master never gets its own): note
        it; True if it is a valid frame of one of the master's ids (a second sender)."""
        self.foreign_frames += 1
        fid = frame.arbitration_id
        name = self._master_ids.get(fid)
        if name is None or frame.is_error_frame:
            self.unknown_frames += 1
            return False
        try:
            self.codec.decode(frame)
        except FrameError:  # no drive takes it either: counted, not a second sender
            self.malformed_frames += 1
            return False
        error: type[SessionError] = (
            SecondMasterError if fid in self._sync_ids else ForeignSenderError
        )
        self._note(fid, error, f"{name} (id 0x{fid:03X})")
        return True

    def rejected(self, frame: can.Message, err: FrameError) -> None:
        """A drive frame the master rejected: a counter conflict is a second sender."""
        fid = frame.arbitration_id
        if isinstance(err, RepeatedCounterError):
            if bytes(frame.data) == self.accepted.get(fid):
                return  # the same frame twice: a duplicate on the bus, not a forgery
            how = "two different frames with one counter"
        elif isinstance(err, StaleCounterError):
            got = self._counter(frame)
            last = self._counter_of(self.accepted.get(fid), frame)
            modulus = self.codec.counter_modulus
            if got is None or last is None or (got - last) % modulus <= modulus // 2:
                return  # a jump ahead: frames lost, not a second sender
            how = "a counter behind the accepted one"
        else:
            return
        name = self._names.get(fid, f"0x{fid:03X}")
        self._note(fid, ForeignSenderError, f"{name} (id 0x{fid:03X}, {how})")

    def _counter(self, frame: can.Message) -> int | None:
        try:
            return int(self.codec.decode_signals(frame)["Counter"])
        except (FrameError, KeyError):
            return None

    def _counter_of(self, data: bytes | bytearray | None, like: can.Message) -> int | None:
        if data is None:
            return None
        copy = can.Message(
            arbitration_id=like.arbitration_id,
            data=data,
            is_fd=like.is_fd,
            bitrate_switch=like.bitrate_switch,
            is_extended_id=like.is_extended_id,
        )
        return self._counter(copy)

    def _note(self, fid: int, error: type[SessionError], what: str) -> None:
        incident = self.incidents.get(fid)
        if incident is None:
            incident = self.incidents[fid] = Incident(error, what)
        incident.count += 1

    # -------------------------------------------------------------------- the verdict
    def error(self, *, before_start: bool = False) -> SessionError | None:
        """The error of the incidents so far (None: none). A second master wins over a
        forger; ``before_start`` words it as a refusal to start."""
        if not self.incidents:
            return None
        ranked = sorted(
            self.incidents.values(), key=lambda x: (x.error is not SecondMasterError, -x.count)
        )
        first = ranked[0]
        on = f" on bus {self.channel!r}" if self.channel else ""
        seen = ", ".join(f"{x.what} ×{x.count}" for x in ranked)
        if first.error is SecondMasterError:
            head = f"another drive master{on}: frames the master did not send ({seen})"
        else:
            head = f"a second sender of this session's frames{on} ({seen})"
        tail = "; refusing to start" if before_start else ""
        return first.error(head + tail)

    def check(self) -> None:
        """Raise the error of the incidents so far, if any."""
        err = self.error()
        if err is not None:
            raise err


class EchoCheck:
    """A status's echoed command counter must be one of the master's recent commands.

    ``window`` commands back: a drive whose newest commands were lost (up to its
    watchdog's worth) still echoes an older one of ours.
    """

    def __init__(self, cfg: Config, modulus: int) -> None:
        periods = math.ceil(cfg.drives.watchdog_timeout_s / cfg.timing.period_s) + 2
        self.modulus = modulus
        self.window = max(1, min(periods, modulus // 2 - 1))
        self._nodes = cfg.robot.node_ids
        self._joints = cfg.robot.joints

    def check(self, statuses: Sequence[DriveStatus], last_sent: int) -> None:
        """:class:`CommandEchoError` unless every status echoes one of the ``window``
        counters up to ``last_sent``."""
        m, w = self.modulus, self.window
        for i, st in enumerate(statuses):
            if (last_sent - st.command_counter) % m >= w:
                raise CommandEchoError(
                    f"drive {self._nodes[i]} ({self._joints[i]}) applies command counter "
                    f"{st.command_counter}, which this master did not send (its last "
                    f"{w} were {(last_sent - w + 1) % m}..{last_sent} mod {m}): the drive "
                    "took a command from another sender"
                )
