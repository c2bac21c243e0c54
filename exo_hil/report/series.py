"""The per-cycle series of a session log's ``run`` phase, from its channels.

``/joint_states`` and ``/joint_targets`` (``foxglove.JointStates``) give the
positions, velocities and torques; ``/controller`` the phase of each cycle and the
ψ̂ entries of its info (their diagonals). The three topics are written once per
cycle each, so their i-th messages belong to the same cycle.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from exo_hil.log import controller as controller_channel
from exo_hil.log import joints as joints_channel
from exo_hil.log.file import SessionLog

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


def psi_entry(name: str) -> bool:
    """Whether the controller's info entry ``name`` is a ψ̂ estimate (what the series
    keeps of ``/controller``)."""
    return name.startswith("psi")


def read_series(log: SessionLog, n: int) -> Series:
    """The :class:`Series` of ``log`` for ``n`` joints (a topic whose messages have
    another joint count gives no samples)."""
    states = joints_channel.read(log, joints_channel.STATES)
    targets = joints_channel.read(log, joints_channel.TARGETS)
    ctrl = controller_channel.read(log, psi_entry)
    m = min(len(states.t_ns), len(targets.t_ns), len(ctrl.t_ns))
    if states.position.shape[1:] != (n,) or targets.position.shape[1:] != (n,):
        m = 0
    rows_run = np.array([i for i in range(m) if ctrl.phase[i] == "run"], dtype=np.intp)
    # the run phase is one stretch of cycles: its rows are views, not copies
    contiguous = len(rows_run) and rows_run[-1] - rows_run[0] + 1 == len(rows_run)
    run: NDArray[np.intp] | slice = (
        slice(int(rows_run[0]), int(rows_run[-1]) + 1) if contiguous else rows_run
    )
    t = (ctrl.t_ns[run] - ctrl.t_ns[rows_run[0]]) * 1e-9 if len(rows_run) else np.zeros(0)
    psi: dict[str, FloatArray] = {}
    for key, values in ctrl.values.items():
        if not key.startswith("psi") or not len(rows_run):
            continue
        if values.shape[1] == n * n:
            square = values[run].reshape(len(rows_run), n, n)
            psi[key] = square[:, np.arange(n), np.arange(n)]
        elif values.shape[1] == n:
            psi[key] = values[run]

    def rows(arr: FloatArray) -> FloatArray:
        return arr[run] if len(rows_run) else np.zeros((0, n))

    return Series(
        t_s=np.asarray(t, dtype=float),
        q=rows(states.position),
        dq=rows(states.velocity),
        tau_applied=rows(states.effort),
        q_ref=rows(targets.position),
        dq_ref=rows(targets.velocity),
        u_cmd=rows(targets.effort),
        psi_diag=psi,
    )
