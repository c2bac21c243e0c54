"""What a session log says: tracking RMS, a limits audit from the raw frames, events.

The limits audit does not trust the controller's own records: it decodes every
torque command the master put on the bus (``/can``, direction ``tx``) and every
status the drives sent (``rx``) with the codec built from the DBC attached to the
log, and checks |u| and |Δu| per joint against the limits in the log's config; and
the positions and speeds the drives reported while ENABLED against the drives' range
of motion (where the drives check it) and over-speed limit.
"""

from __future__ import annotations

import contextlib
import gc
import os
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from exo_hil.can.codec import Codec
from exo_hil.can.messages import DriveState
from exo_hil.config import build_config
from exo_hil.config.limits import config_limits
from exo_hil.config.loader import parse_toml
from exo_hil.config.schema import Config
from exo_hil.errors import DbcError, ExoHilError, UnreadableLogError
from exo_hil.log import can as can_channel
from exo_hil.log import controller as controller_channel
from exo_hil.log import drives as drives_channel
from exo_hil.log import events as events_channel
from exo_hil.log import joints as joints_channel
from exo_hil.log import timing as timing_channel
from exo_hil.log.file import SessionLog, TopicReader, read_log
from exo_hil.log.messages import Packed
from exo_hil.metrics import Chatter, chatter, rms_error
from exo_hil.profiles import status_lsb
from exo_hil.report.frames import BatchDecode, audit_key, frame_audit
from exo_hil.report.series import Series, psi_entry, read_series
from exo_hil.report.timing import CycleTiming, cycle_timing
from exo_hil.runtime.monitor import range_checked

FloatArray = NDArray[np.float64]

#: tolerance of the audit: float round-off only (frames carry exact LSB multiples)
AUDIT_TOL = 1e-9


@dataclass
class JointAudit:
    """Limits audit of one joint, from the recorded frames."""

    joint: str
    node: int
    max_abs_u: float
    max_abs_du: float
    u_limit: float
    du_limit: float
    violations_u: int
    violations_du: int
    max_abs_applied: float
    max_abs_applied_du: float
    violations_applied: int = 0  #: statuses reporting |u| or |Δu| beyond the limits
    #: the range the drives reported while ENABLED, and its limits (drives.position_*;
    #: None where the drives do not check the range: continuous joints)
    min_position: float = float("nan")
    max_position: float = float("nan")
    position_min_limit: float | None = None
    position_max_limit: float | None = None
    violations_range: int = 0  #: enabled statuses outside the range of motion
    max_abs_velocity: float = float("nan")  #: reported while ENABLED
    velocity_limit: float = float("inf")  #: drives.velocity_limit_rad_s
    violations_speed: int = 0  #: enabled statuses over the speed limit


@dataclass
class Analysis:
    """Everything ``exo-hil report`` prints about one log."""

    name: str
    path: str
    truncated: bool
    truncation_reason: str
    controller: str
    joints: list[str]
    samples: int
    rms_velocity_error: list[float]
    rms_position_error: list[float]
    audit: list[JointAudit]
    frames: int
    commands: int
    statuses: int
    undecodable: int
    drive_clamps: list[int]
    drive_rejects: list[int]
    master_rejects: int
    events: list[str]
    series: Series | None = None
    #: log messages that did not decode, per topic (skipped)
    bad_messages: dict[str, int] = field(default_factory=dict)
    #: complete records of the log failed their checks and were skipped
    corrupt: bool = False
    corruption: str = ""  #: what corruption cost, one line
    corrupt_chunks: int = 0
    skipped_messages: int | None = 0  #: messages of the skipped chunks (None: unknown)
    invalid_frames: int = 0  #: ``/can`` records that are not CAN frames (undecodable)
    #: the session's event times, s after the first record of the log (one per event)
    event_times_s: list[float] = field(default_factory=list)
    #: the bus the session used, from the log's metadata ("" in a log that has none)
    bus_interface: str = ""
    bus_channel: str = ""
    drives: str = ""  #: who the drives were: "simulated (…)" or "not started by …"
    drives_simulated: bool | None = None  #: None: not recorded
    #: the control period, s (|Δu| per sample / period_s is the rate in N·m/s)
    period_s: float = 0.0
    #: per joint, of the recorded command frames: the share at the rate limit and of
    #: Δu sign flips (:func:`exo_hil.metrics.chatter`)
    du_at_limit_share: list[float] = field(default_factory=list)
    du_sign_flip_share: list[float] = field(default_factory=list)
    #: the session's clock (``timing.clock``): in realtime the applied torque's rate is
    #: audited while the drives are ENABLED (:func:`_rate_audit`)
    clock: str = "lockstep"
    #: where the cycles went (``/timing``; None: the log has none)
    timing: CycleTiming | None = None
    #: the ``/timing`` messages (kept with the series), t in s after the first record
    timing_series: timing_channel.TimingSeries | None = None
    timing_t_s: FloatArray | None = None

    @property
    def violations(self) -> int:
        """Samples over any limit, all joints."""
        return sum(
            a.violations_u
            + a.violations_du
            + a.violations_applied
            + a.violations_range
            + a.violations_speed
            for a in self.audit
        )

    @property
    def label(self) -> str:
        """The log's name in tables: ``controller:stem`` (the stem alone when the log
        has no controller record, e.g. a session whose drives never answered)."""
        stem = Path(self.path).stem  # whole: a label is never cut mid-word
        return f"{self.controller}:{stem}" if self.controller else stem

    @property
    def verdict(self) -> str:
        """Of the limits audit: FAIL (a violation), NO DATA (no command frame to audit),
        INCOMPLETE (the log is truncated or corrupt: frames were lost, so it has not
        shown that the limits held to the end) or PASS.

        In a corrupt log a |Δu| is taken across the lost frames, so only a commanded
        |u| over its limit (which no lost frame can explain) makes it FAIL; a truncated
        log's frames are complete up to its cut, so any violation in them does.
        """
        if self.truncated and not self.corrupt:
            return "FAIL" if self.violations else "INCOMPLETE"
        if self.corrupt:
            return "FAIL" if any(a.violations_u for a in self.audit) else "INCOMPLETE"
        if self.violations:
            return "FAIL"
        if self.commands == 0:
            return "NO DATA"
        return "PASS"

    def to_json(self) -> dict[str, Any]:
        """A JSON-able dict (without the series)."""
        return {
            "name": self.name,
            "label": self.label,
            "path": self.path,
            "truncated": self.truncated,
            "truncation_reason": self.truncation_reason,
            "controller": self.controller,
            "joints": self.joints,
            "samples": self.samples,
            "rms_velocity_error": self.rms_velocity_error,
            "rms_position_error": self.rms_position_error,
            "audit": [a.__dict__ for a in self.audit],
            "violations": self.violations,
            "frames": self.frames,
            "commands": self.commands,
            "statuses": self.statuses,
            "undecodable": self.undecodable,
            "drive_clamps": self.drive_clamps,
            "drive_rejects": self.drive_rejects,
            "master_rejects": self.master_rejects,
            "events": self.events,
            "bad_messages": self.bad_messages,
            "verdict": self.verdict,
            "corrupt": self.corrupt,
            "corruption": self.corruption,
            "corrupt_chunks": self.corrupt_chunks,
            "skipped_messages": self.skipped_messages,
            "invalid_frames": self.invalid_frames,
            "event_times_s": self.event_times_s,
            "bus_interface": self.bus_interface,
            "bus_channel": self.bus_channel,
            "drives": self.drives,
            "drives_simulated": self.drives_simulated,
            "period_s": self.period_s,
            "clock": self.clock,
            "du_at_limit_share": self.du_at_limit_share,
            "du_sign_flip_share": self.du_sign_flip_share,
            "chattering": Chatter(self.du_at_limit_share, self.du_sign_flip_share).chattering(),
            "timing": self.timing.to_json() if self.timing is not None else None,
        }


@contextlib.contextmanager
def gc_paused() -> Iterator[None]:
    """Hold the cyclic garbage collector off for a block (restored afterwards).

    Reading and analysing a log allocates a few hundred thousand small objects
    (records, frames, tuples) and creates no reference cycles: with the collector on,
    its passes over that growing heap are ~10 % of an analysis (0.15 s a log).
    """
    was_enabled = gc.isenabled()
    gc.disable()
    try:
        yield
    finally:
        if was_enabled:
            gc.enable()


def log_config(log: SessionLog) -> Config:
    """The configuration recorded in the log."""
    text = log.config_toml
    if text is None:
        raise UnreadableLogError(f"{log.path}: the log carries no configuration")
    label = f"{log.path} (recorded config)"
    try:
        return build_config(parse_toml(label, text), label)
    except ExoHilError as err:  # ConfigSyntaxError for TOML that does not parse
        raise UnreadableLogError(f"{log.path}: recorded configuration unreadable: {err}") from err


def log_codec(log: SessionLog, cfg: Config) -> Codec:
    """The codec of the DBC attached to the log (the shipped one if none attached)."""
    cached = log.cache.get("codec")
    if isinstance(cached, Codec):
        return cached
    if cfg.drives.profile != "exo":  # another protocol: the profile decodes its frames
        from exo_hil.profiles import drive_profile

        profiled: Codec = drive_profile(cfg).log_codec(log.attachments)
        return profiled
    name = Path(cfg.bus.dbc).name
    data = log.attachments.get(name)
    if data is None:
        codec = Codec.load(cfg.bus.dbc)
    else:
        source = f"{name} (attached to the log)"  # the same for every log: built once
        try:
            text = data.decode()
        except UnicodeDecodeError as err:
            raise DbcError(f"DBC {source!r} cannot be read: {err}") from err
        codec = Codec.from_text(text, source=source)
    log.cache["codec"] = codec
    return codec


def _periods_between(t_ns: NDArray[np.int64], period_s: float) -> FloatArray | float:
    """How many control periods separate consecutive samples (at least one each): the
    rate steps a drive may take between two of its statuses."""
    if len(t_ns) < 2:
        return 1.0
    gaps = np.diff(t_ns) * 1e-9 / period_s
    return np.maximum(1.0, np.ceil(gaps - 0.25))  # 1.1 periods apart: still one step


def _rate_audit(
    applied: FloatArray,
    t_ns: NDArray[np.int64],
    state: NDArray[np.int64],
    period_s: float,
    *,
    sto: bool,
    realtime: bool,
) -> tuple[FloatArray, FloatArray | float, NDArray[np.bool_]]:
    """(Δ applied torque, periods, judged) of each pair of consecutive statuses of a
    node: the rate limit is held against the judged ones.

    ``realtime``: only the pairs whose later status is ENABLED. An enabled drive
    answers each SYNC, and takes no more slew steps between two answers than the log
    counts periods between them. A stopping drive ramps on its own clock, and reports
    a new fault at once, without a SYNC: its master, held up (the stall that tripped
    the watchdog), reads that report periods late, in whatever cycle it is in, and
    the log says nothing of the periods of ramp between it and the next status. The
    stop ramps are proven where the time is exact: the conformance suite's SM-QS-01,
    and lockstep logs, whose pairs are all judged.

    ``sto`` (``drives.stop_mode = "sto"``): a drive in DISABLED, READY or FAULT that
    reports zero torque took it off at once, as that stop mode does: the safe
    direction, not a slew step (a quick stop, and SS1, ramp)."""
    da = np.diff(applied) if len(applied) > 1 else np.zeros(1)
    judged = np.ones(len(da), dtype=bool)
    if len(state) == len(applied) and len(applied) > 1:
        later = state[1:]
        if realtime:
            judged = later == int(DriveState.ENABLED)
        if sto:
            off = np.isin(
                later, [int(DriveState.DISABLED), int(DriveState.READY), int(DriveState.FAULT)]
            )
            judged &= ~(off & (applied[1:] == 0.0))
    return da, _periods_between(t_ns, period_s), judged


def _motion_audit(cfg: Config, codec: Codec, frames: Any, i: int) -> dict[str, Any]:
    """Range of motion and speed of joint ``i`` from its enabled statuses: the fields
    of :class:`JointAudit` they give (a tolerance of one resolution step of each
    status signal, as the session's own check allows)."""
    node = cfg.robot.node_ids[i]
    state = frames.state[i] if i < len(frames.state) else np.zeros(0, dtype=np.int64)
    enabled = state == int(DriveState.ENABLED)
    q = frames.position[i][enabled] if len(state) else np.zeros(0)
    v = frames.velocity[i][enabled] if len(state) else np.zeros(0)
    v_lim = cfg.drives.velocity_limit_rad_s[i]
    out: dict[str, Any] = {
        "min_position": float(np.min(q)) if len(q) else float("nan"),
        "max_position": float(np.max(q)) if len(q) else float("nan"),
        "max_abs_velocity": float(np.max(np.abs(v))) if len(v) else float("nan"),
        "velocity_limit": v_lim,
        "violations_speed": int(np.sum(np.abs(v) > v_lim + status_lsb(codec, node, "Velocity"))),
    }
    if range_checked(cfg):
        lo, hi = cfg.drives.position_min_rad[i], cfg.drives.position_max_rad[i]
        tol = status_lsb(codec, node, "Position")
        out["position_min_limit"], out["position_max_limit"] = lo, hi
        out["violations_range"] = int(np.sum((q < lo - tol) | (q > hi + tol)))
    return out


#: the topics :func:`analyze` reads in columns, and their readers: a log read for an
#: analysis (:func:`read_for_analysis`) decodes them as it is read and keeps the
#: columns only, not the messages (a long log's report costs ≈ its columns)
ANALYSIS_READERS: dict[str, Callable[[SessionLog], TopicReader]] = {
    can_channel.TOPIC: can_channel.reader,
    controller_channel.TOPIC: controller_channel.reader(psi_entry),  # the series' entries
    joints_channel.STATES: joints_channel.reader(joints_channel.STATES),
    joints_channel.TARGETS: joints_channel.reader(joints_channel.TARGETS),
}


def read_for_analysis(path: str | os.PathLike[str]) -> SessionLog:
    """The session log at ``path``, read for :func:`analyze` (and the other readers of
    its topics' columns: :func:`~exo_hil.report.frames.frame_audit`,
    :func:`~exo_hil.report.series.read_series`): its largest topics are decoded as
    the file is read, and their messages not kept (``docs/log.md``, Memory)."""
    return read_log(path, readers=ANALYSIS_READERS)


class AuditReader:
    """The ``/can`` reader of :func:`read_for_report`: each batch's frames go through
    the frame audit's decoding (:class:`~exo_hil.report.frames.BatchDecode`) as the
    log is read, and only what the audit keeps of them stays, not their columns.

    It decides at its first batch, from the configuration and the DBC the log carries
    (written before its first frame): a log without them, a drive profile's (its frames
    are audited one by one), or a DBC with a message the batch decoder does not take
    keeps its columns as :func:`read_for_analysis` does. The audit is the same either
    way, bit for bit (``tests/log/test_streamed_read.py``)."""

    def __init__(self, log: SessionLog) -> None:
        self.log = log
        self.columns = can_channel.reader(log)
        self.decode: BatchDecode | None = None
        self.nodes: list[int] = []
        self.started = False

    def _start(self) -> None:
        self.started = True
        try:
            cfg = log_config(self.log)
            codec = log_codec(self.log, cfg)
        except Exception:  # the analysis says what is wrong with the log
            return
        if not isinstance(codec, Codec):  # a drive profile's codec: frame by frame
            return
        decoders = {}
        for fid in codec.frame_ids:
            try:
                decoders[fid] = codec.column_decoder(fid)
            except ValueError:  # a layout the batch decoder does not take
                return
        self.nodes = list(cfg.robot.node_ids)
        self.decode = BatchDecode(codec, self.nodes, decoders)

    def feed(self, messages: Packed) -> None:
        """Decode one batch of ``/can`` messages, and audit its frames."""
        if not self.started:
            self._start()
        self.columns.feed(messages)
        if self.decode is not None and not self.decode.add(self.columns.take()):
            raise RuntimeError("a /can frame id the batch decoder does not take")  # checked

    def finish(self) -> None:
        """Keep the frame audit where :func:`analyze` finds it (or the columns)."""
        if self.decode is None or self.decode.total == 0:
            self.columns.finish()  # (no frame: the empty columns, audited as before)
            return
        self.log.cache[audit_key(self.nodes)] = self.decode.result()


#: :data:`ANALYSIS_READERS` with ``/can`` audited as it is read (:class:`AuditReader`)
REPORT_READERS: dict[str, Callable[[SessionLog], TopicReader]] = {
    **ANALYSIS_READERS,
    can_channel.TOPIC: AuditReader,
}


def read_for_report(path: str | os.PathLike[str]) -> SessionLog:
    """The session log at ``path``, read for ``exo-hil report``'s :func:`analyze`: as
    :func:`read_for_analysis`, and the ``/can`` frames audited as they are read, their
    columns not kept. Of such a log :func:`analyze` reads the frames' audit only;
    :func:`~exo_hil.log.can.columns` of it is a ``ValueError`` (``docs/log.md``,
    Memory)."""
    return read_log(path, readers=REPORT_READERS)


def analyze(
    log: SessionLog, *, keep_series: bool = True, timing: bool = True, keep_frames: bool = True
) -> Analysis:
    """Analyse one session log; ``timing``: its ``/timing`` too (:attr:`Analysis.timing`;
    reading it costs ≈ 4 µs a cycle). ``keep_frames=False``: let go of the ``/can``
    columns as soon as the frame audit has what it needs of them (for a caller that
    asks ``log`` no more of its frames than that audit, cached: a long log's report
    then peaks lower by about the columns, ``docs/log.md``)."""
    cfg = log_config(log)
    n = cfg.robot.n
    codec = log_codec(log, cfg)
    nodes = list(cfg.robot.node_ids)
    frames = frame_audit(log, codec, nodes, release=not keep_frames)
    audit = []
    limits = config_limits(cfg)
    for i, node in enumerate(nodes):
        u = frames.commanded[i]
        a = frames.applied[i]
        du = np.diff(u) if len(u) > 1 else np.zeros(1)
        u_lim, du_lim = limits.u_bound[i], limits.du_bound[i]
        # the drives apply one step per period: two statuses n periods apart (a stalled
        # master, lost frames) may differ by n steps -- the step between consecutive
        # commands is still one, as the master sends one command per cycle
        state = frames.state[i] if i < len(frames.state) else np.zeros(0, dtype=np.int64)
        rate_da, periods, judged = _rate_audit(
            a,
            frames.applied_t_ns[i],
            state,
            cfg.timing.period_s,
            sto=cfg.drives.stop_mode == "sto",
            realtime=cfg.timing.clock == "realtime",
        )
        motion = _motion_audit(cfg, codec, frames, i)
        audit.append(
            JointAudit(
                joint=cfg.robot.joints[i],
                node=node,
                max_abs_u=float(np.max(np.abs(u))) if len(u) else 0.0,
                max_abs_du=float(np.max(np.abs(du))),
                u_limit=u_lim,
                du_limit=du_lim,
                violations_u=int(np.sum(np.abs(u) > u_lim + AUDIT_TOL)),
                violations_du=int(np.sum(np.abs(du) > du_lim + AUDIT_TOL)),
                max_abs_applied=float(np.max(np.abs(a))) if len(a) else 0.0,
                max_abs_applied_du=float(np.max(np.abs(rate_da))),
                violations_applied=int(
                    np.sum(np.abs(a) > u_lim + AUDIT_TOL)
                    + np.sum((np.abs(rate_da) > du_lim * periods + AUDIT_TOL) & judged)
                ),
                **motion,
            )
        )
    series = read_series(log, n)
    if len(series.t_s):
        rms_v = rms_error(series.dq_ref, series.dq)
        rms_q = rms_error(series.q_ref, series.q)
    else:
        rms_v = rms_q = [float("nan")] * n
    last = drives_channel.last(log)
    first_raw = log.first(controller_channel.TOPIC)
    first = controller_channel.record(*first_raw) if first_raw else None
    at_limit, flips = [], []
    for i, joint in enumerate(audit):
        u_i = np.asarray(frames.commanded[i], dtype=np.float64)
        ch = chatter(u_i[:, None], [joint.du_limit])
        at_limit.append(ch.at_rate_limit[0])
        flips.append(ch.sign_flips[0])
    events = events_channel.read(log)
    first_frames = log.first(can_channel.TOPIC)
    starts = [e.t_ns for e in events[:1]] + ([first_frames[0]] if first_frames else [])
    t0 = min(starts) if starts else 0
    bus = log.metadata.get("exo_hil.config", {})
    simulated = bus.get("drives_simulated")
    cycles = timing_channel.read(log) if timing else None
    summary = (
        cycle_timing(cycles, clock=cfg.timing.clock, period_s=cfg.timing.period_s, t0_ns=t0)
        if cycles is not None
        else None
    )
    keep_cycles = cycles if keep_series else None
    return Analysis(
        name=log.name,
        path=str(log.path),
        truncated=log.truncated,
        truncation_reason=log.truncation_reason,
        controller=(first.controller or cfg.controller.name) if first is not None else "",
        joints=list(cfg.robot.joints),
        samples=len(series.t_s),
        rms_velocity_error=rms_v,
        rms_position_error=rms_q,
        audit=audit,
        frames=frames.frames,
        commands=frames.commands,
        statuses=frames.statuses,
        undecodable=frames.undecodable,
        drive_clamps=last.drive_clamps if last is not None else [],
        drive_rejects=last.drive_rejects if last is not None else [],
        master_rejects=last.rejected if last is not None else 0,
        events=[e.message for e in events],
        series=series if keep_series else None,
        bad_messages=dict(log.undecodable),
        corrupt=log.corrupt,
        corruption=log.corruption,
        corrupt_chunks=log.corrupt_chunks,
        skipped_messages=log.skipped_messages,
        invalid_frames=frames.invalid,
        event_times_s=[(e.t_ns - t0) * 1e-9 for e in events],
        bus_interface=bus.get("interface", ""),
        bus_channel=bus.get("channel", ""),
        drives=bus.get("drives", ""),
        drives_simulated=None if simulated is None else simulated == "true",
        period_s=cfg.timing.period_s,
        clock=cfg.timing.clock,
        du_at_limit_share=at_limit,
        du_sign_flip_share=flips,
        timing=summary,
        timing_series=keep_cycles,
        timing_t_s=(
            np.asarray((keep_cycles.t_ns - t0) * 1e-9, dtype=np.float64)
            if keep_cycles is not None
            else None
        ),
    )
