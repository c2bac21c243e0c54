"""What a session log says: tracking RMS, a limits audit from the raw frames, events.

The limits audit does not trust the controller's own records: it decodes every
torque command the master put on the bus (``/can``, direction ``tx``) and every
status the drives sent (``rx``) with the codec built from the DBC attached to the
log, and checks |u| and |Δu| per joint against the limits in the log's config.
"""

from __future__ import annotations

import binascii
import re
import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import can
import numpy as np
import tomllib
from numpy.typing import NDArray

from exo_hil.can.codec import Codec
from exo_hil.can.messages import DriveStatus, Message, TorqueCommand
from exo_hil.config import build_config
from exo_hil.config.schema import Config
from exo_hil.errors import ExoHilError, FrameError, LogFileError
from exo_hil.report.logfile import SessionLog

FloatArray = NDArray[np.float64]

#: tolerance of the audit: float round-off only (frames carry exact LSB multiples)
AUDIT_TOL = 1e-9


@dataclass
class Series:
    """Per-cycle arrays of the ``run`` phase, shape (samples, n) unless said."""

    t_s: FloatArray
    q: FloatArray
    dq: FloatArray
    tau_applied: FloatArray
    q_ref: FloatArray
    dq_ref: FloatArray
    u_cmd: FloatArray
    psi_diag: dict[str, FloatArray] = field(default_factory=dict)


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
    #: log messages that were not JSON objects, per topic (skipped)
    bad_messages: dict[str, int] = field(default_factory=dict)

    @property
    def violations(self) -> int:
        """Samples over any limit, all joints."""
        return sum(a.violations_u + a.violations_du + a.violations_applied for a in self.audit)

    def to_json(self) -> dict[str, Any]:
        """A JSON-able dict (without the series)."""
        return {
            "name": self.name,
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
        }


def log_config(log: SessionLog) -> Config:
    """The configuration recorded in the log."""
    text = log.config_toml
    if text is None:
        raise LogFileError(f"{log.path}: the log carries no configuration")
    try:
        return build_config(tomllib.loads(text), f"{log.path} (recorded config)")
    except (tomllib.TOMLDecodeError, ExoHilError) as err:
        raise LogFileError(f"{log.path}: recorded configuration unreadable: {err}") from err


def log_codec(log: SessionLog, cfg: Config) -> Codec:
    """The codec of the DBC attached to the log (the shipped one if none attached)."""
    cached = log.cache.get("codec")
    if isinstance(cached, Codec):
        return cached
    name = Path(cfg.bus.dbc).name
    data = log.attachments.get(name)
    if data is None:
        codec = Codec.load(cfg.bus.dbc)
    else:
        with tempfile.TemporaryDirectory() as tmp:
            path = Path(tmp) / name
            path.write_bytes(data)
            codec = Codec.load(path)
    log.cache["codec"] = codec
    return codec


def _series(log: SessionLog, n: int) -> Series:
    states = log.messages("/joint_states")
    targets = log.messages("/joint_targets")
    ctrl = log.messages("/controller")
    m = min(len(states), len(targets), len(ctrl))
    run = [i for i in range(m) if ctrl[i][1].get("phase") == "run"]
    empty = np.zeros((0, n))

    def arr(rows: list[tuple[int, dict[str, Any]]], key: str) -> FloatArray:
        if not run:
            return empty
        return np.array([rows[i][1][key] for i in run], dtype=float)

    t0 = ctrl[run[0]][0] if run else 0
    t = np.array([(ctrl[i][0] - t0) * 1e-9 for i in run], dtype=float)
    psi: dict[str, FloatArray] = {}
    if run:
        info0 = ctrl[run[0]][1].get("info", {})
        for key in info0:
            if key.startswith("psi") and isinstance(info0[key], list):
                values = [ctrl[i][1]["info"].get(key) for i in run]
                side = round(len(info0[key]) ** 0.5)
                if side * side == len(info0[key]) and side == n:
                    psi[key] = np.array([np.diag(np.reshape(v, (n, n))) for v in values])
                elif len(info0[key]) == n:
                    psi[key] = np.array(values, dtype=float)
    return Series(
        t_s=t,
        q=arr(states, "position"),
        dq=arr(states, "velocity"),
        tau_applied=arr(states, "effort"),
        q_ref=arr(targets, "position"),
        dq_ref=arr(targets, "velocity"),
        u_cmd=arr(targets, "effort"),
        psi_diag=psi,
    )


#: a ``/can`` record exactly as :class:`~exo_hil.runtime.recorder.SessionRecorder`
#: writes it; records of any other shape go through the JSON parser
_CAN_RECORD = re.compile(
    rb'\{"timestamp":\{"sec":\d+,"nsec":\d+\},"id":(\d+),"extended":(true|false),'
    rb'"fd":(true|false),"brs":(true|false),"error":(true|false),"dlc":\d+,'
    rb'"dir":"(rx|tx)","data":"([A-Za-z0-9+/=]*)"\}'
)


def log_frames(log: SessionLog) -> list[tuple[str, can.Message]]:
    """``(direction, frame)`` of every ``/can`` record, as python-can messages."""
    cached = log.cache.get("frames")
    if cached is not None:
        return cached  # type: ignore[no-any-return]
    b64 = binascii.a2b_base64  # base64.b64decode without its argument checks
    out = [
        (
            "rx" if rx else "tx",
            can.Message(
                timestamp=t_ns * 1e-9,
                arbitration_id=ident,
                is_extended_id=ext,
                is_fd=fd,
                bitrate_switch=brs,
                is_error_frame=err,
                data=b64(data),
                is_rx=rx,
            ),
        )
        for t_ns, ident, ext, fd, brs, err, rx, data in _can_fields(log)
    ]
    log.cache["frames"] = out
    return out


def _can_fields(
    log: SessionLog,
) -> list[tuple[int, int, bool, bool, bool, bool, bool, bytes | str]]:
    """(time, id, extended, fd, brs, error, rx, base64 data) of every ``/can`` record:
    by one regex when every record has our recorder's layout, else through JSON."""
    match = _CAN_RECORD.fullmatch
    out = []
    for t_ns, text in log.raw("/can"):
        m = match(text)
        if m is None:
            break
        ident, ext, fd, brs, err, direction, data = m.groups()
        flags = (ext == b"true", fd == b"true", brs == b"true", err == b"true")
        out.append((t_ns, int(ident), *flags, direction == b"rx", data))
    else:
        return out
    return [
        (
            t_ns,
            int(rec["id"]),
            bool(rec.get("extended", False)),
            bool(rec.get("fd", False)),
            bool(rec.get("brs", False)),
            bool(rec.get("error", False)),
            rec.get("dir", "rx") == "rx",
            rec["data"],
        )
        for t_ns, rec in log.messages("/can")
    ]


def decoded_frames(log: SessionLog, codec: Codec) -> list[tuple[str, Message | None]]:
    """``(direction, message)`` of every ``/can`` frame, None where it does not decode.

    Decoded once per log (the limits audit and other readers share the result).
    """
    cached = log.cache.get("decoded_frames")
    if cached is not None:
        return cached  # type: ignore[no-any-return]
    out: list[tuple[str, Message | None]] = []
    decode = codec.decode
    for direction, frame in log_frames(log):
        try:
            msg: Message | None = decode(frame)
        except FrameError:
            msg = None
        out.append((direction, msg))
    log.cache["decoded_frames"] = out
    return out


def analyze(log: SessionLog, *, keep_series: bool = True) -> Analysis:
    """Analyse one session log."""
    cfg = log_config(log)
    n = cfg.robot.n
    codec = log_codec(log, cfg)
    nodes = list(cfg.robot.node_ids)
    index = {node: i for i, node in enumerate(nodes)}
    commanded: list[list[float]] = [[] for _ in nodes]
    applied: list[list[float]] = [[] for _ in nodes]
    frames = decoded_frames(log, codec)
    undecodable = 0
    n_cmd = n_status = 0
    for direction, msg in frames:
        if msg is None:
            undecodable += 1
            continue
        if direction == "tx" and isinstance(msg, TorqueCommand):
            n_cmd += 1
            for sp in msg.setpoints:
                if sp.node in index:
                    commanded[index[sp.node]].append(sp.torque_nm)
        elif direction == "rx" and isinstance(msg, DriveStatus) and msg.node in index:
            n_status += 1
            applied[index[msg.node]].append(msg.torque_nm)
    audit = []
    for i, node in enumerate(nodes):
        u = np.array(commanded[i])
        a = np.array(applied[i])
        du = np.diff(u) if len(u) > 1 else np.zeros(1)
        da = np.diff(a) if len(a) > 1 else np.zeros(1)
        u_lim = max(abs(cfg.limits.torque_min_nm[i]), cfg.limits.torque_max_nm[i])
        du_lim = (
            max(abs(cfg.limits.rate_min_nm_s[i]), cfg.limits.rate_max_nm_s[i]) * cfg.timing.period_s
        )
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
                max_abs_applied_du=float(np.max(np.abs(da))),
                violations_applied=int(
                    np.sum(np.abs(a) > u_lim + AUDIT_TOL) + np.sum(np.abs(da) > du_lim + AUDIT_TOL)
                ),
            )
        )
    series = _series(log, n)
    if len(series.t_s):
        rms_v = np.sqrt(np.mean((series.dq_ref - series.dq) ** 2, axis=0)).tolist()
        rms_q = np.sqrt(np.mean((series.q_ref - series.q) ** 2, axis=0)).tolist()
    else:
        rms_v = rms_q = [float("nan")] * n
    final = log.last("/drives")
    last = final[1] if final else {}
    ctrl = log.messages("/controller")
    return Analysis(
        name=log.name,
        path=str(log.path),
        truncated=log.truncated,
        truncation_reason=log.truncation_reason,
        controller=str(ctrl[0][1].get("controller", cfg.controller.name)) if ctrl else "",
        joints=list(cfg.robot.joints),
        samples=len(series.t_s),
        rms_velocity_error=rms_v,
        rms_position_error=rms_q,
        audit=audit,
        frames=len(frames),
        commands=n_cmd,
        statuses=n_status,
        undecodable=undecodable,
        drive_clamps=list(last.get("drive_clamps", [])),
        drive_rejects=list(last.get("drive_rejects", [])),
        master_rejects=int(last.get("rejected", 0)),
        events=[str(rec.get("message", "")) for _, rec in log.messages("/events")],
        series=series if keep_series else None,
        bad_messages=dict(log.undecodable),
    )
