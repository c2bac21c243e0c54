"""What the virtual exoskeleton reads of the configuration, and nothing more.

:class:`ExoskeletonSpec` is the firmware's own view of a session: the drives' node
ids, the control period, the drives' settings, the plant and the patient (the
sections declared in :mod:`exo_hil.config.exoskeleton`), and the DBC of the exo
profile. The runtime builds it from a whole configuration
(:func:`exo_hil.runtime.exoskeleton_spec.exoskeleton_spec`); the firmware never sees
the rest of it (the controller's gains, the session, the recorder).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from exo_hil.errors import FirmwareError
from firmware_sim.params import DriveParams, PatientParams, PlantParams

__all__ = ["ExoskeletonSpec"]


@dataclass(frozen=True)
class ExoskeletonSpec:
    """The virtual exoskeleton's configuration.

    Parameters
    ----------
    node_ids
        CAN node id of each joint's drive, joint 1 first (n = its length).
    period_s
        Control period T [s]: one physics period per SYNC.
    drives, plant, patient
        The ``[drives]``, ``[plant]`` and ``[patient]`` sections.
    dbc
        The exo profile's DBC (a shipped name or a path), loaded when the caller
        has no codec to share.
    """

    node_ids: tuple[int, ...]
    period_s: float
    drives: DriveParams
    plant: PlantParams
    patient: PatientParams
    dbc: str = "exo.dbc"

    def __post_init__(self) -> None:
        ids = self.node_ids
        if not ids or any(isinstance(i, bool) or not isinstance(i, int) for i in ids):
            raise FirmwareError(f"node_ids: expected one or more int node ids, got {ids!r}")
        if len(set(ids)) != len(ids):
            raise FirmwareError(f"node_ids: expected distinct node ids, got {list(ids)}")
        if not (math.isfinite(self.period_s) and self.period_s > 0):
            raise FirmwareError(f"period_s: expected a finite period > 0 s, got {self.period_s!r}")

    @property
    def n(self) -> int:
        """Joints (drives)."""
        return len(self.node_ids)
