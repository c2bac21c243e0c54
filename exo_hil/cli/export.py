"""``exo-hil export``: the frames of a session log as a candump log or CSV.

Outputs are checked before anything is written (neither may be the input log, nor
the same file as the other) and written whole (:func:`exo_hil.output.written_whole`),
so a failed export leaves no partial file and never touches the log.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import can
import click
import numpy as np

from exo_hil.cli.options import HELP
from exo_hil.errors import UsageError
from exo_hil.log import can as can_channel
from exo_hil.log import controller, drives, joints, timing
from exo_hil.log.file import SessionLog, Skipped, TopicReader, read_log
from exo_hil.output import check_outputs, written_whole
from exo_hil.report.frames import valid_frame_blocks, valid_mask

#: the ``/can`` frames are read into columns as the file is read; the other large
#: topics are counted only (an export of a long log holds its frames' columns, not
#: every message of the log)
READERS: dict[str, Callable[[SessionLog], TopicReader]] = {
    can_channel.TOPIC: can_channel.reader,
    **dict.fromkeys(
        (controller.TOPIC, joints.STATES, joints.TARGETS, drives.TOPIC, timing.TOPIC), Skipped
    ),
}


def _write(path: Path, option: str, frames: can_channel.CanColumns, channel: str) -> None:
    """Write the CAN frames of ``frames`` to ``path`` with python-can's writer for
    ``option``, a block of python-can messages at a time."""
    writer = (
        can.CanutilsLogWriter(path, channel=channel)
        if option == "--candump"
        else can.CSVWriter(path)
    )
    try:
        for block in valid_frame_blocks(frames):
            for msg in block:
                msg.channel = channel
                writer.on_message_received(msg)
    finally:
        writer.stop()


@click.command(
    "export",
    context_settings=HELP,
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
@click.option(
    "-c",
    "--channel",
    "--bus",
    "channel",
    metavar="CHANNEL",
    default="vcan0",
    show_default=True,
    help="Channel name written into the candump log (--bus is an alias).",
)
def command(log: Path, candump: Path | None, csv: Path | None, channel: str) -> None:
    """Export every frame of LOG for cantools decode, can.player or other CAN tools.

    Records of the log's /can channel that are not CAN frames (an id beyond 11 bits,
    29 when extended; a payload longer than 8 bytes, or for CAN FD not one of 0-8, 12,
    16, 20, 24, 32, 48, 64 bytes; a damaged message) are skipped and counted.
    """
    targets = [(o, t) for o, t in (("--candump", candump), ("--csv", csv)) if t is not None]
    if not targets:
        raise UsageError("export needs --candump OUT.log or --csv OUT.csv")
    check_outputs(targets, others={"the input log": log})
    # UnreadableLogError (exit 2): not a session log
    session = read_log(log, readers=READERS)
    frames = can_channel.columns(session)
    valid = int(np.count_nonzero(valid_mask(frames)))
    skipped = frames.count - valid + session.undecodable.get(can_channel.TOPIC, 0)
    if not valid:
        found = (
            f"none of its {frames.count} /can frames is a valid CAN frame"
            if frames.count
            else "no CAN frames"
        )
        raise UsageError(f"{log}: {found} (expected an exo-hil session log with a /can channel)")
    with written_whole(targets) as paths:  # both complete, or neither written
        for (option, target), path in zip(targets, paths, strict=True):
            try:
                _write(path, option, frames, channel)
            except OSError as err:  # named by its target, not by the temporary file
                raise UsageError(
                    f"{option} {target}: cannot write the file: {err.strerror or err}"
                ) from err
    for _, target in targets:
        click.echo(f"{valid} frames -> {target}")
    if skipped:
        click.echo(
            f"note: {log}: {skipped} /can record(s) that are not valid CAN frames skipped",
            err=True,
        )
    if session.truncated:
        click.echo(f"note: {log} is truncated ({session.truncation_reason})", err=True)
    if session.corrupt:
        click.echo(f"note: {log} is corrupt: {session.corruption}", err=True)
