"""The exoskeleton-and-arm models: URDF generator and the shipped default-size URDFs."""

from __future__ import annotations

from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from exo_hil.config.schema import Config


def urdf_text(cfg: Config) -> str:
    """URDF text of the model the plant of ``cfg`` simulates (``cfg.plant``, n joints).

    Raises :class:`~firmware_sim.plant.PlantError` for a joint count without a model.
    Its gravity is :func:`firmware_sim.plant.effective_gravity_m_s2` (arm support).
    """
    from firmware_sim.plant import urdf_for

    return urdf_for(cfg.plant, cfg.robot.n)
