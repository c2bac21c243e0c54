"""Output files of the commands: checked before the work starts, written whole.

A command that runs for minutes (a session, a conformance suite) and then cannot write
its result has lost that result; a file written in place and interrupted is half a
file. So the paths are checked up front, and results go to a temporary file in the
same folder that is renamed over the target only once it is complete.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import tempfile
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from exo_hil.errors import UsageError


def check_output(path: Path, what: str, *, not_same_as: Mapping[str, Path | None] = {}) -> None:
    """Refuse an output ``path`` that cannot be written, or that is another file of the
    same command (``not_same_as``: description -> path); ``what`` names the option."""
    target = path.resolve()
    for name, other in not_same_as.items():
        if other is not None and Path(other).resolve() == target:
            raise UsageError(f"{what} {path}: is {name}; give another path")
    if target.is_dir():
        raise UsageError(f"{what} {path}: is a directory; expected a file path")
    parent = target.parent
    while not parent.exists():  # the folder will be created: check its first existing parent
        parent = parent.parent
    if not parent.is_dir():
        raise UsageError(f"{what} {path}: {parent} is not a directory")
    if not os.access(parent, os.W_OK | os.X_OK):
        raise UsageError(f"{what} {path}: {parent} is not writable")


def write_whole(path: Path, data: bytes, what: str) -> None:
    """Write ``data`` to ``path`` through a temporary file renamed over it at the end:
    the file is either the old one or complete, never half written."""
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", dir=path.parent)
    except OSError as err:
        raise UsageError(f"{what} {path}: cannot create the file: {err.strerror or err}") from err
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
        os.replace(tmp, path)
    except OSError as err:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise UsageError(f"{what} {path}: cannot write the file: {err.strerror or err}") from err


def finite(value: Any) -> Any:
    """``value`` (nested dicts and lists) with every NaN or infinity -- a number
    without a value -- replaced by None, as standard JSON has no NaN."""
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, dict):
        return {k: finite(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [finite(v) for v in value]
    return value


def strict_json(data: Any) -> str:
    """``data`` as standard JSON: NaN and infinities (no value) become ``null``."""
    return json.dumps(finite(data), indent=2, allow_nan=False)
