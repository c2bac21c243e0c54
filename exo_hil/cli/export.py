"""``exo-hil export``: the frames of a session log as a candump log or CSV.

Outputs are checked before anything is written (neither may be the input log, nor
the same file as the other), written to a temporary file in the target's folder and
renamed over the target only once complete, so a failed export leaves no partial
file and never touches the log. A target that is not a regular file (``/dev/stdout``,
a pipe) is written in place.
"""

from __future__ import annotations

import contextlib
import errno
import os
import secrets
import stat
from pathlib import Path

import can
import click

from exo_hil.errors import LogFileError, UsageError
from exo_hil.report.frames import valid_frames
from exo_hil.report.logfile import read_log


def _same_file(a: Path, b: Path) -> bool:
    if a.resolve() == b.resolve():
        return True
    try:
        return os.path.samefile(a, b)
    except OSError:  # one of them does not exist (yet)
        return False


def _check_outputs(log: Path, targets: list[tuple[str, Path]]) -> None:
    for option, target in targets:
        if _same_file(target, log):
            raise UsageError(
                f"{option} {target}: is the input log {log}; expected another output path"
            )
    if len(targets) == 2 and _same_file(targets[0][1], targets[1][1]):
        raise UsageError(
            f"--candump and --csv are the same file ({targets[0][1]}); "
            "expected two different output paths"
        )


def _is_special(target: Path) -> bool:
    """Whether ``target`` exists and is not a regular file (a device, a pipe)."""
    try:
        return not stat.S_ISREG(os.stat(target).st_mode)
    except OSError:
        return False


def _cannot_create(option: str, target: Path, err: OSError) -> UsageError:
    folder = target.parent
    while not folder.exists() and folder != folder.parent:
        folder = folder.parent
    reason = f"{folder} is not a folder" if not folder.is_dir() else err.strerror or str(err)
    return UsageError(f"{option} {target}: cannot create the file: {reason}")


def _temporary(option: str, target: Path) -> Path:
    """A new empty file next to ``target`` (mode as any new file: 0666 less the umask)."""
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
        raise _cannot_create(option, target, err) from err


def _write(option: str, path: Path, target: Path, frames: list[can.Message], channel: str) -> None:
    """Write ``frames`` to ``path`` (``target`` or its temporary file)."""
    try:
        writer = (
            can.CanutilsLogWriter(path, channel=channel)
            if option == "--candump"
            else can.CSVWriter(path)
        )
        try:
            for msg in frames:
                msg.channel = channel
                writer.on_message_received(msg)
        finally:
            writer.stop()
    except OSError as err:
        raise UsageError(
            f"{option} {target}: cannot write the file: {err.strerror or err}"
        ) from err


def write_outputs(targets: list[tuple[str, Path]], frames: list[can.Message], channel: str) -> None:
    """Write every target, each through a temporary file; rename them all over their
    targets only once all are complete (none is left behind on a failure)."""
    temporary: dict[Path, Path] = {}
    try:
        for option, target in targets:
            if _is_special(target):  # a device or a pipe: written as it is
                _write(option, target, target, frames, channel)
                continue
            tmp = temporary[target] = _temporary(option, target)
            _write(option, tmp, target, frames, channel)
        for option, target in targets:
            done = temporary.get(target)
            if done is None:
                continue
            try:
                os.replace(done, target)
            except OSError as err:
                raise UsageError(
                    f"{option} {target}: cannot write the file: {err.strerror or err}"
                ) from err
            del temporary[target]
    finally:
        for tmp in temporary.values():
            with contextlib.suppress(OSError):
                os.unlink(tmp)


@click.command(
    "export",
    epilog=(
        "Exit codes: 0 written; 2 usage error: a log that cannot be read or has no valid "
        "CAN frame, no output, an output that is the input log or cannot be written."
    ),
)
@click.argument("log", type=click.Path(path_type=Path))
@click.option(
    "--candump",
    "candump",
    type=click.Path(dir_okay=False, path_type=Path),
    default=None,
    help="Write a candump -L style log (python-can .log writer).",
)
@click.option(
    "--csv",
    "csv",
    type=click.Path(dir_okay=False, path_type=Path),
    default=None,
    help="Write a CSV (python-can .csv writer).",
)
@click.option("--channel", default="vcan0", help="Channel name written into the candump log.")
def command(log: Path, candump: Path | None, csv: Path | None, channel: str) -> None:
    """Export every frame of LOG for cantools decode, can.player or other CAN tools.

    Records of the log's /can channel that are not CAN frames (an id beyond 11 bits,
    29 when extended; a payload longer than 8 bytes, or for CAN FD not one of 0-8, 12,
    16, 20, 24, 32, 48, 64 bytes; malformed JSON) are skipped and counted.
    """
    targets = [(o, t) for o, t in (("--candump", candump), ("--csv", csv)) if t is not None]
    if not targets:
        raise UsageError("export needs --candump OUT.log or --csv OUT.csv")
    _check_outputs(log, targets)
    try:
        session = read_log(log)
    except LogFileError as err:  # a path that is not a readable log: bad input, as in report
        raise UsageError(str(err)) from err
    frames, skipped = valid_frames(session)
    if not frames:
        records = len(session.raw("/can"))
        found = (
            f"none of its {records} /can records is a valid CAN frame"
            if records
            else "no CAN frames"
        )
        raise UsageError(f"{log}: {found} (expected an exo-hil session log with a /can channel)")
    messages = [msg for _, msg in frames]
    write_outputs(targets, messages, channel)
    for _, target in targets:
        click.echo(f"{len(messages)} frames -> {target}")
    if skipped:
        click.echo(
            f"note: {log}: {skipped} /can record(s) that are not valid CAN frames skipped",
            err=True,
        )
    if session.truncated:
        click.echo(f"note: {log} is truncated ({session.truncation_reason})", err=True)
    if session.corrupt:
        click.echo(f"note: {log} is corrupt: {session.corruption}", err=True)
