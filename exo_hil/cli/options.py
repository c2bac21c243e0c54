"""Options shared by several commands."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, TypeVar

import click

F = TypeVar("F", bound=Callable[..., Any])


def config_option(func: F) -> F:
    """``--config NAME|PATH``: a shipped config name or a TOML file."""
    decorator = click.option(
        "--config",
        "config_source",
        metavar="NAME|PATH",
        default=None,
        help="Shipped config name (e.g. example3) or path to a TOML file "
        "[default: the built-in defaults, the paper's Example 3].",
    )
    return decorator(func)


def overrides_from(**values: Any) -> dict[str, Any]:
    """Dotted-key config overrides from options that were given (not None)."""
    return {key.replace("__", "."): v for key, v in values.items() if v is not None}
