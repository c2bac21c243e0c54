"""Control library (placeholder module docstring; filled by the control issue)."""
