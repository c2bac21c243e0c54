"""The joint-drive firmware: what the rest of the tree imports.

:class:`Drive` is one joint drive, a column of a :class:`~firmware_sim.bank.DriveBank`
(the drives of an exoskeleton stepped as one); the scalar reference it is held to is
:class:`~firmware_sim.reference.ReferenceDrive`, its settings and counters are in
:mod:`firmware_sim.settings`, its limits in :mod:`firmware_sim.limits`.
"""

from __future__ import annotations

from firmware_sim.bank import Drive, DriveBank
from firmware_sim.reference import ReferenceDrive
from firmware_sim.settings import SS1, STO, DriveCounters, DriveSettings, StatusWindow

__all__ = [
    "SS1",
    "STO",
    "Drive",
    "DriveBank",
    "DriveCounters",
    "DriveSettings",
    "ReferenceDrive",
    "StatusWindow",
]
