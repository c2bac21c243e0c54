"""The virtual exoskeleton's narrow configuration, built from a whole configuration."""

from __future__ import annotations

from exo_hil.config.schema import Config
from firmware_sim.spec import ExoskeletonSpec

__all__ = ["exoskeleton_spec"]


def exoskeleton_spec(cfg: Config) -> ExoskeletonSpec:
    """What the virtual exoskeleton of ``cfg`` reads: ``robot.node_ids``,
    ``timing.period_s``, the ``[drives]``, ``[plant]`` and ``[patient]`` sections and
    ``bus.dbc`` (every caller, the runtime, ``exo-hil firmware``, the tools and the
    tests, builds it here)."""
    return ExoskeletonSpec(
        node_ids=cfg.robot.node_ids,
        period_s=cfg.timing.period_s,
        drives=cfg.drives,
        plant=cfg.plant,
        patient=cfg.patient,
        dbc=cfg.bus.dbc,
    )
