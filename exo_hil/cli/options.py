"""Options shared by several commands."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, TypeVar

import click

from exo_hil.config.loader import DEFAULT_CONFIG, Overrides

F = TypeVar("F", bound=Callable[..., Any])


def config_option(func: F) -> F:
    """``--config NAME|PATH``: a shipped config name or a TOML file."""
    decorator = click.option(
        "--config",
        "config_source",
        metavar="NAME|PATH",
        default=None,
        help="Shipped config name (e.g. example3) or path to a TOML file "
        f"[default: {DEFAULT_CONFIG}, the paper's Example 3].",
    )
    return decorator(func)


def overrides_from(**values: Any) -> Overrides:
    """Dotted-key config overrides from options that were given (not None).

    ``timing__duration_s=duration`` becomes the override ``timing.duration_s``. Its
    origin, which error messages name, is the option of the running command that
    holds that value (``--duration``), when there is one.
    """
    ctx = click.get_current_context(silent=True)
    out = Overrides()
    for key, value in values.items():
        if value is not None:
            out.set(key.replace("__", "."), value, origin=_option_of(ctx, key, value))
    return out


def _option_of(ctx: click.Context | None, key: str, value: Any) -> str | None:
    """The flag (``--duration``) of the option of ``ctx`` whose value is ``value``.

    The option holding this very object wins; among several (or none), the one named
    like the key (``duration`` for ``timing__duration_s``, ``controller`` for
    ``controller__name``). None when no option of the command matches.
    """
    if ctx is None:
        return None
    options = [
        p
        for p in ctx.command.params
        if isinstance(p, click.Option) and p.name is not None and p.name in ctx.params
    ]
    same = [p for p in options if ctx.params[p.name or ""] is value]
    if len(same) != 1:
        section, field = key.split("__")[0], key.split("__")[-1]
        names = [field, field.rsplit("_", 1)[0], section]  # best first
        candidates = [p for p in options if _equal(ctx.params[p.name or ""], value)] or options
        same = sorted(
            (p for p in candidates if p.name in names), key=lambda p: names.index(p.name or "")
        )
    if not same:
        return None
    flags = same[0].opts
    return next((f for f in flags if f.startswith("--")), flags[0])


def _equal(a: Any, b: Any) -> bool:
    try:
        return bool(a == b) and type(a) is type(b)
    except Exception:
        return False
