"""``exo-hil export``: the frames of a session log as a candump log or CSV."""

from __future__ import annotations

from pathlib import Path

import can
import click

from exo_hil.errors import UsageError
from exo_hil.report.frames import log_frames
from exo_hil.report.logfile import read_log


@click.command("export")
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
    """Export every frame of LOG for cantools decode, can.player or other CAN tools."""
    if candump is None and csv is None:
        raise UsageError("export needs --candump OUT.log or --csv OUT.csv")
    session = read_log(log)
    frames = [msg for _, msg in log_frames(session)]
    for target in (candump, csv):
        if target is None:
            continue
        target.parent.mkdir(parents=True, exist_ok=True)
        writer = (
            can.CanutilsLogWriter(target, channel=channel)
            if target == candump
            else can.CSVWriter(target)
        )
        try:
            for msg in frames:
                msg.channel = channel
                writer.on_message_received(msg)
        finally:
            writer.stop()
        click.echo(f"{len(frames)} frames -> {target}")
    if session.truncated:
        click.echo(f"note: {log} is truncated ({session.truncation_reason})", err=True)
