"""Output files of the commands: checked before the work starts, written whole.

A command that runs for minutes (a session, a conformance suite) and then cannot write
its result has lost that result; a file written in place and interrupted is half a
file. So the paths are checked up front, and results go to a temporary file in the
same folder that is renamed over the target only once it is complete.
"""

from __future__ import annotations

import contextlib
import errno
import json
import math
import os
import secrets
import stat
from collections.abc import Iterator, Mapping, Sequence
from pathlib import Path
from typing import Any

from exo_hil.errors import UsageError


def same_file(a: Path, b: Path) -> bool:
    """Whether ``a`` and ``b`` name one file (the same path, or a link to it)."""
    if a.resolve() == b.resolve():
        return True
    try:
        return os.path.samefile(a, b)
    except OSError:  # one of them does not exist (yet)
        return False


def check_output(path: Path, what: str, *, not_same_as: Mapping[str, Path | None] = {}) -> None:
    """Refuse an output ``path`` that cannot be written, or that is another file of the
    same command (``not_same_as``: description -> path); ``what`` names the option."""
    for name, other in not_same_as.items():
        if other is not None and same_file(path, Path(other)):
            raise UsageError(f"{what} {path}: is {name}; expected another path")
    target = path.resolve()
    if target.is_dir():
        raise UsageError(f"{what} {path}: is a folder; expected a file path")
    parent = target.parent
    while not parent.exists():  # the folder will be created: check its first existing parent
        parent = parent.parent
    if not parent.is_dir():
        raise UsageError(f"{what} {path}: {parent} is not a folder")
    if not os.access(parent, os.W_OK | os.X_OK):
        raise UsageError(f"{what} {path}: {parent} is not writable")


def check_outputs(
    outputs: Sequence[tuple[str, Path | None]], *, others: Mapping[str, Path | None] = {}
) -> None:
    """:func:`check_output` for every output given (option, path; None: not given), none
    of them the same file as another output or as one of ``others``."""
    given = [(what, path) for what, path in outputs if path is not None]
    for what, path in given:
        not_same = {**others, **{f"the {w} file": p for w, p in given if w != what}}
        check_output(path, what, not_same_as=not_same)


def _in_place(target: Path) -> bool:
    """Whether ``target`` exists and is not a regular file (a device, a pipe): such a
    target is written as it is (renaming over ``/dev/stdout`` would replace it)."""
    try:
        return not stat.S_ISREG(os.stat(target).st_mode)
    except OSError:
        return False


def _temporary(what: str, target: Path) -> Path:
    """A new empty file next to ``target``, with the mode any new file gets."""
    try:
        target.parent.mkdir(parents=True, exist_ok=True)
        for _ in range(100):
            tmp = target.with_name(f".{target.name}.{os.getpid()}.{secrets.token_hex(4)}.tmp")
            try:
                os.close(os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666))
            except FileExistsError:
                continue
            return tmp
        raise FileExistsError(errno.EEXIST, "no free temporary file name", str(target))
    except OSError as err:
        folder = target.parent
        while not folder.exists() and folder != folder.parent:
            folder = folder.parent
        reason = f"{folder} is not a folder" if not folder.is_dir() else err.strerror or err
        raise UsageError(f"{what} {target}: cannot create the file: {reason}") from err


@contextlib.contextmanager
def written_whole(targets: Sequence[tuple[str, Path]]) -> Iterator[list[Path]]:
    """The paths to write ``targets`` (option, path) through: a temporary file next to
    each, renamed over it once the block has written them all; on any failure none is
    renamed and the temporaries are removed, so no target is ever half written. An
    ``OSError`` of the block becomes a one-line :class:`UsageError` naming its target."""
    paths: list[Path] = []
    temporary: dict[Path, tuple[str, Path]] = {}
    try:
        for what, target in targets:
            if _in_place(target):
                paths.append(target)
                continue
            tmp = _temporary(what, target)
            temporary[tmp] = (what, target)
            paths.append(tmp)
        try:
            yield paths
        except OSError as err:
            failed = Path(err.filename) if err.filename else None
            what, target = temporary.get(failed, targets[0]) if failed else targets[0]
            raise UsageError(
                f"{what} {target}: cannot write the file: {err.strerror or err}"
            ) from err
        for tmp, (what, target) in list(temporary.items()):
            try:
                os.replace(tmp, target)
            except OSError as err:
                raise UsageError(
                    f"{what} {target}: cannot write the file: {err.strerror or err}"
                ) from err
            del temporary[tmp]
    finally:
        for tmp in temporary:
            with contextlib.suppress(OSError):
                os.unlink(tmp)


def write_whole(path: Path, data: bytes, what: str) -> None:
    """Write ``data`` to ``path`` whole (see :func:`written_whole`)."""
    with written_whole([(what, path)]) as (tmp,), open(tmp, "wb") as f:
        f.write(data)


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
