"""The exo profile's drive master, where older code imports it from.

It lives in :mod:`exo_hil.profiles.exo_master` (beside the cia402 and moteus
masters), so that the profiles do not import the runtime that picks them. Patch
names there, not here: this module only re-exports them.
"""

from __future__ import annotations

from exo_hil.profiles.exo_master import DriveMaster, FrameWatch
from exo_hil.profiles.polling import MasterCounters

__all__ = ["DriveMaster", "FrameWatch", "MasterCounters"]
