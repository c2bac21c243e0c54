"""The bus side of the virtual exoskeleton for each drive profile.

``exo`` is :class:`firmware_sim.exoskeleton.VirtualExoskeleton` itself; the others
put the same drives (:mod:`firmware_sim.drive`: physics, clamps, encoder, watchdog,
fault latching, defect switches) behind another protocol.
"""

from __future__ import annotations

from typing import Any

import can

from exo_hil.can.codec import Codec
from exo_hil.errors import FirmwareError
from firmware_sim.spec import ExoskeletonSpec


def virtual_exoskeleton(
    bus: can.BusABC | None,
    spec: ExoskeletonSpec,
    *,
    codec: Codec | None = None,
    key: bytes | None = None,
    **kwargs: Any,
) -> Any:
    """The virtual exoskeleton of ``spec.drives.profile`` on ``bus`` (``codec``: the exo
    profile's, when the caller has loaded it already; ``key``: the installation key of
    the exo profile's authenticated protocol, which the other profiles do not have)."""
    profile = spec.drives.profile
    if profile == "exo":
        from firmware_sim.exoskeleton import VirtualExoskeleton

        return VirtualExoskeleton(bus, codec or Codec.load(spec.dbc), spec, key=key, **kwargs)
    if profile == "cia402":
        from firmware_sim.profiles.cia402 import Cia402Exoskeleton

        return Cia402Exoskeleton(bus, spec, **kwargs)
    if profile == "moteus":
        from firmware_sim.profiles.moteus import MoteusExoskeleton

        return MoteusExoskeleton(bus, spec, **kwargs)
    raise FirmwareError(f"drives.profile: expected exo, cia402 or moteus, got {profile!r}")
