"""The CAN layer: DBC protocol, shared codec, bus opening, virtual bus, bus load.

Knows nothing of control. Submodules are imported lazily by their users so that
``import exo_hil.can`` stays cheap.
"""
