"""exo-hil: hardware-in-the-loop CAN actuator controller for rehabilitation exoskeletons.

Importing this package is cheap: it imports no vendor driver, no physics engine and
starts nothing. The pieces live in subpackages:

- :mod:`exo_hil.control` -- the FFDL-MFACC control law and its baselines (numpy only);
- :mod:`exo_hil.can` -- the DBC protocol, the shared codec, bus opening, the
  cross-process virtual bus and bus-load analysis;
- :mod:`exo_hil.config` -- TOML configuration loaded into frozen dataclasses;
- :mod:`exo_hil.runtime` -- the HIL session that joins bus, codec, controller and clock.
"""

from exo_hil.errors import ExoHilError

__version__ = "0.1.0"

__all__ = ["ExoHilError", "__version__"]
