"""Reading a session log, complete or truncated.

A session killed mid-run leaves an MCAP file without its summary and footer, whose
last chunk was never written. :func:`read_log` streams the records and stops at the
first one that is incomplete, so every complete chunk is read; ``SessionLog.truncated``
then says so. Messages are decoded from JSON into plain dicts.
"""

from __future__ import annotations

import json
import os
from collections import defaultdict
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from mcap.exceptions import McapError
from mcap.records import Attachment, Channel, DataEnd, Footer, Message, Metadata
from mcap.stream_reader import StreamReader

from exo_hil.errors import LogFileError


@dataclass
class SessionLog:
    """The decoded content of one session log."""

    path: Path
    truncated: bool = False
    truncation_reason: str = ""
    topics: dict[str, list[tuple[int, dict[str, Any]]]] = field(
        default_factory=lambda: defaultdict(list)
    )
    metadata: dict[str, dict[str, str]] = field(default_factory=dict)
    attachments: dict[str, bytes] = field(default_factory=dict)

    def messages(self, topic: str) -> list[tuple[int, dict[str, Any]]]:
        """``(log_time_ns, message)`` pairs of ``topic``, in log order."""
        return self.topics.get(topic, [])

    @property
    def config_toml(self) -> str | None:
        """The resolved configuration the session ran with."""
        meta = self.metadata.get("exo_hil.config")
        if meta and "toml" in meta:
            return meta["toml"]
        data = self.attachments.get("config.toml")
        return data.decode() if data is not None else None

    @property
    def name(self) -> str:
        """A short name for tables: the config name and the log file's stem."""
        meta = self.metadata.get("exo_hil.config", {})
        return meta.get("name", self.path.stem)


def read_log(path: str | os.PathLike[str]) -> SessionLog:
    """Read every complete record of an MCAP session log."""
    p = Path(path)
    try:
        f = open(p, "rb")  # noqa: SIM115 - closed below
    except OSError as err:
        raise LogFileError(f"{p}: cannot open the session log: {err.strerror or err}") from err
    out = SessionLog(path=p)
    channels: dict[int, str] = {}
    finished = False
    with f:
        try:
            for record in StreamReader(f, record_size_limit=64 * 1024 * 1024).records:
                if isinstance(record, Message):
                    topic = channels.get(record.channel_id)
                    if topic is not None:
                        out.topics[topic].append((record.log_time, json.loads(record.data)))
                elif isinstance(record, Channel):
                    channels[record.id] = record.topic
                elif isinstance(record, Metadata):
                    out.metadata[record.name] = dict(record.metadata)
                elif isinstance(record, Attachment):
                    out.attachments[record.name] = bytes(record.data)
                elif isinstance(record, DataEnd | Footer):
                    finished = True
        except (McapError, EOFError, ValueError, KeyError, OSError) as err:
            out.truncated = True
            out.truncation_reason = f"{type(err).__name__}: {err}"
        except Exception as err:  # a corrupt chunk can fail inside a decompressor
            out.truncated = True
            out.truncation_reason = f"{type(err).__name__}: {err}"
    if not finished and not out.truncated:
        out.truncated = True
        out.truncation_reason = "no footer (the writer did not finish)"
    if not channels and not out.metadata:
        raise LogFileError(f"{p}: not an exo-hil MCAP session log (no channels found)")
    return out
