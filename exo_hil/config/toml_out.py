"""Writing a resolved configuration back as TOML (for ``exo-hil config show``)."""

from __future__ import annotations

import json
import math
from collections.abc import Mapping
from typing import Any


def _value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if math.isinf(v):
            return "inf" if v > 0 else "-inf"
        return repr(v)
    if isinstance(v, str):
        return json.dumps(v, ensure_ascii=False)
    if isinstance(v, list | tuple):
        return "[" + ", ".join(_value(x) for x in v) + "]"
    raise TypeError(f"cannot write {type(v).__name__} as TOML")


def dump_toml(data: Mapping[str, Any], _prefix: str = "") -> str:
    """Serialise a nested mapping of scalars, lists and tables to TOML text."""
    lines: list[str] = []
    tables: list[tuple[str, Mapping[str, Any]]] = []
    for key, v in data.items():
        if isinstance(v, Mapping):
            tables.append((key, v))
        else:
            lines.append(f"{key} = {_value(v)}")
    out = "\n".join(lines)
    for key, table in tables:
        name = f"{_prefix}{key}"
        scalars = {k: x for k, x in table.items() if not isinstance(x, Mapping)}
        body = dump_toml(scalars) if scalars else ""
        block = f"[{name}]\n{body}".rstrip("\n")
        out += ("\n\n" if out else "") + block
        nested = {k: x for k, x in table.items() if isinstance(x, Mapping)}
        if nested:
            out += "\n\n" + dump_toml(nested, f"{name}.")
    return out.strip("\n") + ("\n" if not _prefix else "")
