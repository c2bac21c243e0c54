"""The controller seam the runtime codes against: :class:`Controller`, :class:`Observation`.

The runtime builds one :class:`Observation` per sample and calls
``controller.update(obs)``; the returned torque command (shape (n,), N·m) is
already inside the actuator box (amplitude, and rate against ``u_applied_nm``).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np

from exo_hil.control._checks import FloatArray

InfoValue = float | list[float] | str


@dataclass(frozen=True, eq=False)
class Observation:
    """What a controller sees at sample s (all arrays shape (n,)).

    Attributes
    ----------
    t_s : float
        Sample time, s.
    q_rad, dq_rad_s : ndarray
        Measured joint positions (rad) and velocities (rad/s) at s.
    u_applied_nm : ndarray or None
        Torque the drives report as applied at s-1, N·m (None: not reported; the
        controller then uses its own last command).
    q_ref_rad, dq_ref_rad_s, ddq_ref_rad_s2 : ndarray
        Reference position, velocity, acceleration at the current sample s.
    dq_ref_next_rad_s : ndarray
        Desired velocity one sample ahead, y_d(s+1), rad/s.
    """

    t_s: float
    q_rad: FloatArray
    dq_rad_s: FloatArray
    u_applied_nm: FloatArray | None
    q_ref_rad: FloatArray
    dq_ref_rad_s: FloatArray
    ddq_ref_rad_s2: FloatArray
    dq_ref_next_rad_s: FloatArray


@runtime_checkable
class Controller(Protocol):
    """A joint-torque controller the runtime can swap by name.

    ``update()`` runs once per control period, in realtime sessions under locked memory
    (``mlockall``), where any new mapping is populated at once and stalls its cycle:
    allocate buffers (and make a solver's first set-up) when the controller is built,
    not on a rare path of ``update()``. The runtime maps numpy's BLAS buffer before the
    loop (:func:`exo_hil.runtime.clock.warm_numerics`).
    """

    n: int

    def reset(self) -> None:
        """Return to the initial state."""
        ...

    def update(self, obs: Observation) -> FloatArray:
        """Return the torque command for sample s, shape (n,), N·m, inside the box."""
        ...

    def info(self) -> dict[str, InfoValue]:
        """JSON-able internals of the last update, for logging."""
        ...


def info_value(arr: FloatArray) -> list[float]:
    """Flatten an array into a JSON-able list of floats (row-major)."""
    values: list[float] = np.ravel(np.asarray(arr, dtype=np.float64)).tolist()
    return values
