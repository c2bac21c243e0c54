"""The per-cycle series of a session log's ``run`` phase, from its JSON records.

The records a :class:`~exo_hil.runtime.recorder.SessionRecorder` writes have one fixed
layout, so the few arrays the analysis needs (positions, velocities, efforts, the
phase, the ψ̂ diagonals) are cut out of the record text by a regular expression and
parsed as one flat list of numbers per field: about five times faster than decoding
every record as JSON, which was the largest part of analysing a log. Each record of a
topic must match the layout and every array must hold the expected count of numbers,
or the topic is decoded as JSON instead (logs of other writers, hand-edited records);
the tests hold both paths equal.
"""

from __future__ import annotations

import json
import re
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from exo_hil.report.logfile import SessionLog

FloatArray = NDArray[np.float64]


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


_HEAD = rb'\{"timestamp":\{"sec":\d+,"nsec":\d+\},'
_JOINT_STATE = re.compile(
    _HEAD + rb'"name":\[[^\]]*\],"position":\[([^\]]*)\],"velocity":\[([^\]]*)\],'
    rb'"effort":\[([^\]]*)\]\}'
)
_CONTROLLER = re.compile(_HEAD + rb'"cycle":-?\d+,"phase":"([A-Za-z_]*)",.*\}', re.DOTALL)


def read_series(log: SessionLog, n: int, *, fast: bool = True) -> Series:
    """The :class:`Series` of ``log`` for ``n`` joints (``fast=False``: through JSON)."""
    if fast:
        got = _fast_series(log, n)
        if got is not None:
            return got
    return _json_series(log, n)


def _numbers(groups: list[bytes], count: int) -> FloatArray | None:
    """``groups`` (the text inside one JSON array each) as a (rows, count) array, or
    None unless every group holds exactly ``count`` numbers."""
    if count < 1 or any(g.count(b",") != count - 1 for g in groups):
        return None
    if not groups:
        return np.zeros((0, count))
    try:
        flat = np.array(b",".join(groups).split(b","), dtype=np.float64)
    except ValueError:  # null, a string, an empty array ...
        return None
    return flat.reshape(len(groups), count)


def _fast_series(log: SessionLog, n: int) -> Series | None:
    states = [_JOINT_STATE.fullmatch(d) for _, d in log.raw("/joint_states")]
    targets = [_JOINT_STATE.fullmatch(d) for _, d in log.raw("/joint_targets")]
    ctrl_raw = log.raw("/controller")
    ctrl = [_CONTROLLER.fullmatch(d) for _, d in ctrl_raw]
    if not all(states) or not all(targets) or not all(ctrl):
        return None
    m = min(len(states), len(targets), len(ctrl))
    run = [i for i in range(m) if ctrl[i].group(1) == b"run"]  # type: ignore[union-attr]
    columns: list[FloatArray] = []
    for matches in (states, targets):
        for k in (1, 2, 3):
            arr = _numbers([matches[i].group(k) for i in run], n)  # type: ignore[union-attr]
            if arr is None:
                return None
            columns.append(arr)
    t0 = ctrl_raw[run[0]][0] if run else 0
    t = np.array([(ctrl_raw[i][0] - t0) * 1e-9 for i in run], dtype=float)
    psi: dict[str, FloatArray] = {}
    if run:
        try:
            info0 = json.loads(ctrl_raw[run[0]][1]).get("info", {})
        except ValueError:
            return None
        for key, value in info0.items():
            if not (key.startswith("psi") and isinstance(value, list)):
                continue
            if len(value) not in (n, n * n):
                continue
            pattern = re.compile(b'"' + re.escape(key.encode()) + rb'":\[([^\]]*)\]')
            found = [pattern.search(ctrl_raw[i][1]) for i in run]
            if not all(found):
                return None
            arr = _numbers([f.group(1) for f in found], len(value))  # type: ignore[union-attr]
            if arr is None:
                return None
            if len(value) == n * n:
                arr = arr.reshape(len(run), n, n)[:, np.arange(n), np.arange(n)]
            psi[key] = arr
    q, dq, tau, q_ref, dq_ref, u_cmd = columns
    return Series(t, q, dq, tau, q_ref, dq_ref, u_cmd, psi)


def _json_series(log: SessionLog, n: int) -> Series:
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
