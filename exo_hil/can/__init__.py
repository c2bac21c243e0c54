"""The CAN layer: DBC protocol, shared codec, bus opening, virtual bus, bus load.

Knows nothing of control. Submodules are imported lazily by their users so that
``import exo_hil.can`` stays cheap; ``open_bus`` and ``Codec`` are re-exported
lazily too.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from exo_hil.can.bus import open_bus
    from exo_hil.can.codec import Codec

__all__ = ["Codec", "open_bus"]


def __getattr__(name: str) -> Any:
    if name == "open_bus":
        from exo_hil.can.bus import open_bus

        return open_bus
    if name == "Codec":
        from exo_hil.can.codec import Codec

        return Codec
    raise AttributeError(f"module 'exo_hil.can' has no attribute {name!r}")
