"""The virtual exoskeleton: emulated joint-drive firmware in front of a PyBullet plant.

It speaks the exo-hil drive protocol (``dbc/exo.dbc``) through the shared codec in
:mod:`exo_hil.can` and knows nothing of the controller. Importing this package does
not import pybullet.
"""
