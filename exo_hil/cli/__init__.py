"""The ``exo-hil`` command line."""
