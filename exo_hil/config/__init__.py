"""Configuration: TOML files under ``configs/`` loaded into frozen dataclasses.

>>> from exo_hil.config import load_config
>>> cfg = load_config("example3")
>>> cfg.robot.n
5
"""

from exo_hil.config.loader import (
    DEFAULT_CONFIG,
    Overrides,
    build_config,
    config_to_dict,
    env_overrides,
    load_config,
    shipped_configs,
)
from exo_hil.config.schema import Config
from exo_hil.config.toml_out import dump_toml

__all__ = [
    "DEFAULT_CONFIG",
    "Config",
    "Overrides",
    "build_config",
    "config_to_dict",
    "dump_toml",
    "env_overrides",
    "load_config",
    "shipped_configs",
]
