"""The patient's arm: passive joint properties, spasticity, voluntary effort, payload.

All torques are joint torques [N·m] acting on the plant in addition to the drives'.
"""

from __future__ import annotations

import math
import random

from firmware_sim.params import PatientParams, joint_values


class Patient:
    """Torques of the patient on each joint, one evaluation per control period.

    For joint i at time t with position q and velocity dq::

        τ_i = −k_i (q − q_rest,i) − d_i dq                        (passive)
              − s_i (|dq| − v_th) sign(dq)   if |dq| > v_th       (spasticity)
              + e_i(t)                                            (voluntary effort)
              + payload_nm                   if i = payload_joint and t ≥ payload_start_s

    ``e_i`` is seeded white noise through a first-order low-pass at
    ``effort_bandwidth_hz``, scaled so its stationary standard deviation is
    ``effort_nm``. The payload is the paper's Example 2: a constant external joint
    torque (sign as configured) from its start time.
    """

    __slots__ = (
        "_a",
        "_d",
        "_effort",
        "_gain",
        "_gauss",
        "_k",
        "_n",
        "_payload_from_s",
        "_payload_nm",
        "_rest",
        "_s",
        "_thr",
        "p",
        "payload_index",
    )

    def __init__(self, params: PatientParams, n: int, *, period_s: float, seed: int = 0) -> None:
        self.p = params
        self._n = n
        self._k = list(joint_values(params.stiffness_nm_rad, n))
        self._d = list(joint_values(params.damping_nm_s_rad, n))
        self._s = list(joint_values(params.spasticity_nm_s_rad, n))
        self._rest = list(joint_values(params.rest_pose_rad, n))
        self._thr = params.spasticity_threshold_rad_s
        a = math.exp(-2.0 * math.pi * params.effort_bandwidth_hz * period_s)
        self._a = a
        # AR(1) x' = a x + g w, w ~ N(0,1): stationary std = g / sqrt(1 - a²).
        self._gain = [e * math.sqrt(1.0 - a * a) for e in joint_values(params.effort_nm, n)]
        self._effort = [0.0] * n
        self._gauss = random.Random(seed).gauss
        self.payload_index = params.payload_joint - 1
        self._payload_nm = params.payload_nm
        self._payload_from_s = params.payload_start_s - 1e-12

    @property
    def active(self) -> bool:
        """Whether any term can be non-zero (else :meth:`torques` is all zeros)."""
        p = self.p
        return bool(any(self._k) or any(self._d) or any(self._s) or any(self._gain) or p.payload_nm)

    def torques(self, t_s: float, q: list[float], dq: list[float]) -> list[float]:
        """Patient torques at time ``t_s`` for the state (q, dq); advances the effort noise."""
        thr = self._thr
        a = self._a
        gauss = self._gauss
        effort = self._effort
        out: list[float] = []
        for i, (qi, v, k, rest, d, s, g) in enumerate(
            zip(q, dq, self._k, self._rest, self._d, self._s, self._gain, strict=True)
        ):
            tau = -k * (qi - rest) - d * v
            if s and abs(v) > thr:
                tau -= s * (abs(v) - thr) * (1.0 if v > 0 else -1.0)
            if g:
                e = a * effort[i] + g * gauss(0.0, 1.0)
                effort[i] = e
                tau += e
            out.append(tau)
        payload = self._payload_nm
        if payload and t_s >= self._payload_from_s and self.payload_index < self._n:
            out[self.payload_index] += payload
        return out
