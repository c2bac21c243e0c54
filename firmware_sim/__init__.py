"""The virtual exoskeleton: emulated joint-drive firmware in front of a PyBullet plant.

It speaks the exo-hil drive protocol (``dbc/exo.dbc``) through the shared codec in
:mod:`exo_hil.can` and knows nothing of the controller. Importing this package does
not import pybullet.

Modules, in the order a frame meets them (bus -> firmware -> plant -> status):
:mod:`~firmware_sim.bus_side` (frames in: checks, sessions, rejects),
:mod:`~firmware_sim.exoskeleton` (``VirtualExoskeleton``: the cycle -- SYNC, physics,
clocks -- of drives + plant + patient on a bus), :mod:`~firmware_sim.drive` (the
drives: the scalar firmware :mod:`~firmware_sim.reference`, with
:mod:`~firmware_sim.limits` and :mod:`~firmware_sim.settings`, and the n drives as one
compiled bank, :mod:`~firmware_sim.bank`),
:mod:`~firmware_sim.encoder`, :mod:`~firmware_sim.plant` (PyBullet),
:mod:`~firmware_sim.patient`, :mod:`~firmware_sim.defects` (defect injection),
:mod:`~firmware_sim.models.anthropometry` (the URDF generator).

What it reads of the configuration is :class:`~firmware_sim.spec.ExoskeletonSpec`
(node ids, period, the ``[drives]``, ``[plant]``, ``[patient]`` sections of
:mod:`~firmware_sim.params`, declared in :mod:`exo_hil.config.exoskeleton`), built
from a whole configuration by :func:`exo_hil.runtime.exoskeleton_spec.exoskeleton_spec`.
"""
