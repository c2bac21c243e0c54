"""The exoskeleton-and-arm models: URDF generator and the shipped default-size URDFs."""

from __future__ import annotations

from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from firmware_sim.spec import ExoskeletonSpec


def urdf_text(spec: ExoskeletonSpec) -> str:
    """URDF text of the model the plant of ``spec`` simulates (``spec.plant``, n joints).

    Raises :class:`~firmware_sim.plant.PlantError` for a joint count without a model.
    Its gravity is :func:`firmware_sim.plant.effective_gravity_m_s2` (arm support).
    """
    from firmware_sim.plant import urdf_for

    return urdf_for(spec.plant, spec.n)
