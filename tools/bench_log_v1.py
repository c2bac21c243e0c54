"""The baseline of ``tools/bench_log.py``: the session recorder of log format version
1, as it was (trimmed of file-error handling), and the calls today's session makes
on a recorder turned into that recorder's API as the session of that time made them.

- :class:`LeanMcapWriter`: the MCAP writer of its own that v1 used (chunks compressed
  with the ``zstandard``/``lz4`` packages, the summary section written by hand);
- :class:`JsonRecorder`: hand-formatted JSON records on it (``foxglove.JointState``
  named JSON, base64 CAN payloads);
- :class:`V1Session`: today's ``drive_states``/``controller``/``drives``/``timing``
  calls as v1's session made them (``record``/``record_json``).

Used by the benchmark only; nothing in ``exo_hil`` imports it.
"""

from __future__ import annotations

import json
import os
import struct
import zlib
from binascii import b2a_base64 as _b64
from collections import defaultdict
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import IO, Any

import can
import numpy as np
from mcap.data_stream import RecordBuilder
from mcap.opcode import Opcode
from mcap.records import (
    Attachment,
    AttachmentIndex,
    Channel,
    Chunk,
    ChunkIndex,
    DataEnd,
    Footer,
    Header,
    Metadata,
    MetadataIndex,
    Schema,
    Statistics,
    SummaryOffset,
)

from exo_hil.log.timing import NO_PARTS, Parts

MAGIC = b"\x89MCAP0\r\n"
#: opcode (u8), record length (u64), channel id (u16), sequence (u32), log, publish time
_MESSAGE = struct.Struct("<BQHIQQ")
_MESSAGE_FIELDS = 2 + 4 + 8 + 8
#: opcode (u8), record length (u64), channel id (u16), byte length of the entries (u32)
_INDEX_HEAD = struct.Struct("<BQHI")


class LeanMcapWriter:
    """Write an MCAP file: ``start``, register schemas/channels, add messages, ``finish``.

    Parameters
    ----------
    out
        A binary file opened for writing.
    chunk_size
        Uncompressed chunk size that triggers a flush, bytes.
    compression
        ``"zstd"``, ``"lz4"`` or ``""`` (none).
    """

    def __init__(self, out: IO[bytes], *, chunk_size: int = 65536, compression: str = "zstd"):
        self._out = out
        self._chunk_size = chunk_size
        self._compression = compression
        self._compress: Any
        if compression == "zstd":
            import zstandard

            self._compress = zstandard.ZstdCompressor(level=3).compress
        elif compression == "lz4":
            import lz4.frame

            self._compress = lz4.frame.compress
        elif compression == "":
            self._compress = bytes
        else:
            raise ValueError(f"compression: expected zstd, lz4 or none, got {compression!r}")
        self._offset = 0
        self._chunk = bytearray()
        self._chunk_start = 0
        self._chunk_end = 0
        self._chunk_index: dict[int, list[int]] = defaultdict(list)
        self._schemas: list[Schema] = []
        self._channels: list[Channel] = []
        self._chunk_indexes: list[ChunkIndex] = []
        self._attachment_indexes: list[AttachmentIndex] = []
        self._metadata_indexes: list[MetadataIndex] = []
        self._counts: dict[int, int] = defaultdict(int)
        self._message_count = 0
        self._start_time = 0
        self._end_time = 0
        self._finished = False

    # ------------------------------------------------------------- low level
    def _write(self, data: bytes | bytearray) -> None:
        self._out.write(data)
        self._offset += len(data)

    def _record(self, record: Any) -> tuple[int, int]:
        builder = RecordBuilder()
        record.write(builder)
        data: bytes = builder.end()  # type: ignore[no-untyped-call]
        start = self._offset
        self._write(data)
        return start, len(data)

    # ---------------------------------------------------------------- public
    def start(self, profile: str = "", library: str = "exo-hil") -> None:
        """Write the magic and the header."""
        self._write(MAGIC)
        self._record(Header(profile=profile, library=library))

    def register_schema(self, name: str, encoding: str, data: bytes) -> int:
        """Add a schema; return its id."""
        schema = Schema(id=len(self._schemas) + 1, name=name, encoding=encoding, data=data)
        self._schemas.append(schema)
        self._record(schema)
        return schema.id

    def register_channel(
        self,
        topic: str,
        message_encoding: str,
        schema_id: int,
        metadata: dict[str, str] | None = None,
    ) -> int:
        """Add a channel; return its id."""
        channel = Channel(
            id=len(self._channels) + 1,
            topic=topic,
            message_encoding=message_encoding,
            schema_id=schema_id,
            metadata=dict(metadata or {}),
        )
        self._channels.append(channel)
        self._record(channel)
        return channel.id

    def add_message(
        self, channel_id: int, log_time: int, data: bytes, publish_time: int, sequence: int = 0
    ) -> None:
        """Append one message to the open chunk (flushing the chunk when it is full).

        The per-channel counts and the time range of the statistics are taken from
        each chunk's index when it is flushed, not kept up per message.
        """
        chunk = self._chunk
        if not chunk:
            self._chunk_start = self._chunk_end = log_time
        elif log_time > self._chunk_end:
            self._chunk_end = log_time
        elif log_time < self._chunk_start:
            self._chunk_start = log_time
        self._chunk_index[channel_id] += (log_time, len(chunk))
        chunk += _MESSAGE.pack(
            Opcode.MESSAGE,
            _MESSAGE_FIELDS + len(data),
            channel_id,
            sequence & 0xFFFFFFFF,
            log_time,
            publish_time,
        )
        chunk += data
        if len(chunk) >= self._chunk_size:
            self.flush_chunk()

    def flush_chunk(self) -> None:
        """Write the open chunk and its message indexes (no-op when empty)."""
        raw = bytes(self._chunk)
        if not raw:
            return
        chunk = Chunk(
            compression=self._compression,
            data=self._compress(raw),
            message_start_time=self._chunk_start,
            message_end_time=self._chunk_end,
            uncompressed_crc=zlib.crc32(raw),
            uncompressed_size=len(raw),
        )
        chunk_start, chunk_length = self._record(chunk)
        offsets: dict[int, int] = {}
        index_start = self._offset
        if self._message_count == 0 or self._chunk_start < self._start_time:
            self._start_time = self._chunk_start
        self._end_time = max(self._end_time, self._chunk_end)
        for channel_id, flat in self._chunk_index.items():
            self._counts[channel_id] += len(flat) // 2
            self._message_count += len(flat) // 2
            # a MessageIndex record, packed at once from the flat (time, offset) list
            offsets[channel_id] = self._offset
            body = 8 * len(flat)
            self._write(
                _INDEX_HEAD.pack(Opcode.MESSAGE_INDEX, 2 + 4 + body, channel_id, body)
                + struct.pack(f"<{len(flat)}Q", *flat)
            )
        self._chunk_indexes.append(
            ChunkIndex(
                message_start_time=self._chunk_start,
                message_end_time=self._chunk_end,
                chunk_start_offset=chunk_start,
                chunk_length=chunk_length,
                message_index_offsets=offsets,
                message_index_length=self._offset - index_start,
                compression=self._compression,
                compressed_size=len(chunk.data),
                uncompressed_size=len(raw),
            )
        )
        self._chunk = bytearray()
        self._chunk_index = defaultdict(list)
        self._out.flush()

    def add_attachment(
        self, create_time: int, log_time: int, name: str, media_type: str, data: bytes
    ) -> None:
        """Write an attachment record (outside any chunk)."""
        record = Attachment(
            create_time=create_time, log_time=log_time, name=name, media_type=media_type, data=data
        )
        offset, length = self._record(record)
        self._attachment_indexes.append(
            AttachmentIndex(
                offset=offset,
                length=length,
                create_time=create_time,
                log_time=log_time,
                data_size=len(data),
                name=name,
                media_type=media_type,
            )
        )

    def add_metadata(self, name: str, data: dict[str, str]) -> None:
        """Write a metadata record (outside any chunk)."""
        offset, length = self._record(Metadata(name=name, metadata=dict(data)))
        self._metadata_indexes.append(MetadataIndex(offset=offset, length=length, name=name))

    def finish(self) -> None:
        """Close the open chunk and write the summary and the footer."""
        if self._finished:
            return
        self._finished = True
        self.flush_chunk()
        self._record(DataEnd(data_section_crc=0))
        summary_start = self._offset
        groups: list[tuple[int, int, int]] = []

        def group(opcode: int, records: list[Any]) -> None:
            if not records:
                return
            start = self._offset
            for record in records:
                self._record(record)
            groups.append((opcode, start, self._offset - start))

        group(Opcode.SCHEMA, self._schemas)
        group(Opcode.CHANNEL, self._channels)
        stats = Statistics(
            message_count=self._message_count,
            schema_count=len(self._schemas),
            channel_count=len(self._channels),
            attachment_count=len(self._attachment_indexes),
            metadata_count=len(self._metadata_indexes),
            chunk_count=len(self._chunk_indexes),
            message_start_time=self._start_time,
            message_end_time=self._end_time,
            channel_message_counts=dict(self._counts),
        )
        group(Opcode.STATISTICS, [stats])
        group(Opcode.CHUNK_INDEX, self._chunk_indexes)
        group(Opcode.ATTACHMENT_INDEX, self._attachment_indexes)
        group(Opcode.METADATA_INDEX, self._metadata_indexes)
        summary_offset_start = self._offset
        for opcode, start, length in groups:
            self._record(SummaryOffset(group_opcode=opcode, group_start=start, group_length=length))
        self._record(
            Footer(
                summary_start=summary_start,
                summary_offset_start=summary_offset_start,
                summary_crc=0,
            )
        )
        self._write(MAGIC)
        self._out.flush()


_TIME = {
    "type": "object",
    "properties": {"sec": {"type": "integer"}, "nsec": {"type": "integer"}},
    "required": ["sec", "nsec"],
}

_NUMBERS = {"type": "array", "items": {"type": "number"}}

SCHEMAS: dict[str, dict[str, Any]] = {
    "exo_hil.CanFrame": {
        "title": "exo_hil.CanFrame",
        "description": "One CAN or CAN FD frame as seen by the drive master",
        "type": "object",
        "properties": {
            "timestamp": _TIME,
            "id": {"type": "integer", "description": "arbitration id"},
            "extended": {"type": "boolean"},
            "fd": {"type": "boolean"},
            "brs": {"type": "boolean", "description": "bit-rate switch"},
            "error": {"type": "boolean", "description": "error frame"},
            "dlc": {"type": "integer", "description": "payload length in bytes"},
            "dir": {"type": "string", "enum": ["tx", "rx"]},
            "data": {"type": "string", "contentEncoding": "base64"},
        },
        "required": ["timestamp", "id", "dlc", "dir", "data"],
    },
    "foxglove.JointState": {
        "title": "foxglove.JointState",
        "description": "State of a set of joints",
        "type": "object",
        "properties": {
            "timestamp": _TIME,
            "name": {"type": "array", "items": {"type": "string"}},
            "position": _NUMBERS,
            "velocity": _NUMBERS,
            "effort": _NUMBERS,
        },
    },
    "foxglove.Log": {
        "title": "foxglove.Log",
        "description": "A log message",
        "type": "object",
        "properties": {
            "timestamp": _TIME,
            "level": {
                "type": "integer",
                "description": "1 debug, 2 info, 3 warning, 4 error, 5 fatal",
                "oneOf": [{"const": v} for v in range(6)],
            },
            "message": {"type": "string"},
            "name": {"type": "string"},
            "file": {"type": "string"},
            "line": {"type": "integer"},
        },
    },
    "exo_hil.Controller": {
        "title": "exo_hil.Controller",
        "description": "Controller internals of one cycle",
        "type": "object",
        "properties": {
            "timestamp": _TIME,
            "cycle": {"type": "integer"},
            "phase": {"type": "string"},
            "controller": {"type": "string"},
            "solve_time_s": {"type": "number"},
            "info": {"type": "object", "description": "controller-specific internals"},
        },
    },
    "exo_hil.Drives": {
        "title": "exo_hil.Drives",
        "description": "Per-drive state, fault bits and counters",
        "type": "object",
        "properties": {
            "timestamp": _TIME,
            "cycle": {"type": "integer"},
            "node": {"type": "array", "items": {"type": "integer"}},
            "state": {"type": "array", "items": {"type": "string"}},
            "faults": {"type": "array", "items": {"type": "integer"}},
            "command_counter": {"type": "array", "items": {"type": "integer"}},
            "clamped": {"type": "array", "items": {"type": "integer"}},
            "rejected": {"type": "integer", "description": "frames the master rejected"},
            "drive_clamps": {"type": "array", "items": {"type": "integer"}},
            "drive_rejects": {"type": "array", "items": {"type": "integer"}},
        },
    },
    "exo_hil.Timing": {
        "title": "exo_hil.Timing",
        "description": "Cycle timing",
        "type": "object",
        "properties": {
            "timestamp": _TIME,
            "cycle": {"type": "integer"},
            "phase": {"type": "string"},
            "cycle_time_s": {"type": "number"},
            "jitter_s": {"type": "number"},
            "overruns": {"type": "integer"},
        },
    },
}

TOPICS: dict[str, str] = {
    "/can": "exo_hil.CanFrame",
    "/joint_states": "foxglove.JointState",
    "/joint_targets": "foxglove.JointState",
    "/controller": "exo_hil.Controller",
    "/drives": "exo_hil.Drives",
    "/events": "foxglove.Log",
    "/timing": "exo_hil.Timing",
}

LEVELS = {"debug": 1, "info": 2, "warning": 3, "error": 4, "fatal": 5}


def _stamp(t_ns: int) -> str:
    return f'{{"sec":{t_ns // 1_000_000_000},"nsec":{t_ns % 1_000_000_000}}}'


def _floats(values: Iterable[float]) -> str:
    """A JSON array of floats (``NaN``/``Infinity`` as ``json.dumps`` writes them)."""
    if isinstance(values, np.ndarray):
        text = str(values.tolist())  # repr of every float, as json.dumps writes them
        if "n" not in text:  # neither nan nor inf
            return text
    return json.dumps([float(v) for v in values], allow_nan=True)


class JsonRecorder(can.Listener):
    """Writes a session's frames and per-cycle records to an MCAP file.

    Parameters
    ----------
    path
        The MCAP file to create (its folder is created too).
    joint_names
        Names of the joints, for the ``foxglove.JointState`` channels.
    clock_ns
        Gives the log time of a frame (the session's clock, in ns).
    """

    def __init__(
        self,
        path: str | os.PathLike[str],
        joint_names: Sequence[str],
        *,
        chunk_size: int = 65536,
        compression: str = "zstd",
        clock_ns: Any = None,
    ) -> None:
        self.path = Path(path)
        self._file = open(self.path, "wb")  # noqa: SIM115 - closed in close()
        out = self._file
        self._writer = LeanMcapWriter(
            out, chunk_size=chunk_size, compression="" if compression == "none" else compression
        )
        self._writer.start(profile="", library="exo-hil")
        schema_ids = {
            name: self._writer.register_schema(
                name=name, encoding="jsonschema", data=json.dumps(schema).encode()
            )
            for name, schema in SCHEMAS.items()
        }
        self._channels = {
            topic: self._writer.register_channel(
                topic=topic, message_encoding="json", schema_id=schema_ids[schema]
            )
            for topic, schema in TOPICS.items()
        }
        self._seq = dict.fromkeys(self._channels, 0)
        self._add = self._writer.add_message
        self._can_id = self._channels["/can"]
        self._can_seq = 0
        self._can_heads: dict[tuple[int, bool, bool, bool, bool, int, bool], bytes] = {}
        self._stamp_ns = -1
        self._stamp_text = ""
        self._can_stamp = b""
        self._names = "[" + ",".join(json.dumps(n) for n in joint_names) + "]"
        self._clock_ns = clock_ns
        self.last_ns = 0
        self.closed = False
        self.messages = 0

    def use_clock(self, clock_ns: Any) -> None:
        """Take the log time of frames from ``clock_ns()`` (the session's clock, ns)."""
        self._clock_ns = clock_ns

    # ----------------------------------------------------------------- writing
    def _write(self, topic: str, t_ns: int, payload: str) -> None:
        seq = self._seq[topic] = self._seq[topic] + 1
        self._add(self._channels[topic], t_ns, payload.encode(), t_ns, seq)
        self.messages += 1
        self.last_ns = t_ns

    def _stamp(self, t_ns: int) -> str:
        # every frame and record of a cycle has the same log time: format it once
        if t_ns != self._stamp_ns:
            self._stamp_ns = t_ns
            self._stamp_text = _stamp(t_ns)
            self._can_stamp = f'{{"timestamp":{self._stamp_text},'.encode()
        return self._stamp_text

    def add_metadata(self, name: str, data: Mapping[str, str]) -> None:
        """Store a metadata record (e.g. the resolved config)."""
        self._writer.add_metadata(name, dict(data))

    def add_attachment(self, name: str, media_type: str, data: bytes, t_ns: int = 0) -> None:
        """Attach a file (config, DBC, URDF)."""
        self._writer.add_attachment(
            create_time=t_ns, log_time=t_ns, name=name, media_type=media_type, data=data
        )

    def on_message_received(self, msg: can.Message) -> None:
        """Log one frame; ``/can`` direction is ``rx`` unless python-can marked it ours."""
        if self.closed:
            return
        t_ns = self._clock_ns() if self._clock_ns is not None else int(msg.timestamp * 1e9)
        data = msg.data
        key = (
            msg.arbitration_id,
            msg.is_extended_id,
            msg.is_fd,
            msg.bitrate_switch,
            msg.is_error_frame,
            len(data),
            msg.is_rx,
        )
        head = self._can_heads.get(key)
        if head is None:  # the fields after the timestamp, the same for every such frame
            head = self._can_heads[key] = (
                f'"id":{msg.arbitration_id},'
                f'"extended":{"true" if msg.is_extended_id else "false"},'
                f'"fd":{"true" if msg.is_fd else "false"},'
                f'"brs":{"true" if msg.bitrate_switch else "false"},'
                f'"error":{"true" if msg.is_error_frame else "false"},'
                f'"dlc":{len(data)},"dir":"{"rx" if msg.is_rx else "tx"}","data":"'
            ).encode()
        self._stamp(t_ns)  # sets _can_stamp
        payload = b"".join((self._can_stamp, head, _b64(data, newline=False), b'"}'))
        seq = self._can_seq = self._can_seq + 1
        self._add(self._can_id, t_ns, payload, t_ns, seq)
        self.messages += 1
        self.last_ns = t_ns

    def joint_state(
        self,
        topic: str,
        t_ns: int,
        position: Iterable[float],
        velocity: Iterable[float],
        effort: Iterable[float],
    ) -> None:
        """Write a ``foxglove.JointState`` to ``/joint_states`` or ``/joint_targets``."""
        payload = (
            f'{{"timestamp":{self._stamp(t_ns)},"name":{self._names},'
            f'"position":{_floats(position)},"velocity":{_floats(velocity)},'
            f'"effort":{_floats(effort)}}}'
        )
        self._write(topic, t_ns, payload)

    def record(self, topic: str, t_ns: int, fields: Mapping[str, Any]) -> None:
        """Write a JSON record (``/controller``, ``/drives``, ``/timing``)."""
        body = json.dumps(fields, separators=(",", ":"), allow_nan=True)
        self._write(topic, t_ns, f'{{"timestamp":{self._stamp(t_ns)},{body[1:]}')

    def record_json(self, topic: str, t_ns: int, members: str) -> None:
        """Write a record whose members (``"a":1,"b":[2]``) are already JSON text."""
        self._write(topic, t_ns, f'{{"timestamp":{self._stamp(t_ns)},{members}}}')

    def event(self, t_ns: int, level: str, message: str, name: str = "exo_hil") -> None:
        """Write a ``foxglove.Log`` entry to ``/events``."""
        fields = {"level": LEVELS[level], "message": message, "name": name, "file": "", "line": 0}
        self.record("/events", t_ns, fields)

    def stop(self) -> None:
        """python-can Listener hook: same as :meth:`close`."""
        self.close()

    def close(self) -> None:
        """Finish the file (summary, footer). Safe to call twice.

        After a write error it only closes the file: the error was raised once,
        where it happened, and the file ends at its last complete chunk."""
        if self.closed:
            return
        self.closed = True
        try:
            self._writer.finish()
        finally:
            self._file.close()


class V1Session:
    """The calls of today's session, made on the v1 recorder as its session made them."""

    def __init__(self, rec: JsonRecorder) -> None:
        self.rec = rec
        self.states_json = ""
        self.nodes_json = "[]"

    def drive_states(
        self, nodes: Sequence[int], states: Sequence[str], faults: Sequence[int]
    ) -> None:
        self.nodes_json = json.dumps(list(nodes))
        self.states_json = f'"state":{json.dumps(list(states))},"faults":{list(faults)}'

    def controller(
        self, t_ns: int, cycle: int, phase: str, law: str, solve_s: float, info: Mapping[str, Any]
    ) -> None:
        fields = {"cycle": cycle, "phase": phase, "controller": law, "solve_time_s": solve_s}
        self.rec.record("/controller", t_ns, {**fields, "info": info})

    def drives(
        self, t_ns: int, cycle: int, counters: Sequence[int], rejected: int, **final: Any
    ) -> None:
        if final:
            self.rec.record("/drives", t_ns, {"cycle": cycle, "rejected": rejected, **final})
            return
        self.rec.record_json(
            "/drives",
            t_ns,
            f'"cycle":{cycle},"node":{self.nodes_json},{self.states_json},'
            f'"command_counter":{list(counters)},"rejected":{rejected}',
        )

    def timing(
        self,
        t_ns: int,
        cycle: int,
        phase: str,
        cycle_s: float,
        late_s: float,
        overruns: int,
        parts: Parts = NO_PARTS,
        cpu_s: float = 0.0,
    ) -> None:
        """v1's ``/timing`` (it had no parts of the cycle: ``parts``, ``cpu_s`` dropped)."""
        self.rec.record_json(
            "/timing",
            t_ns,
            f'"cycle":{cycle},"phase":"{phase}","cycle_time_s":{float(cycle_s)!r},'
            f'"jitter_s":{float(late_s)!r},"overruns":{overruns}',
        )

    def robot_description(self, urdf: str, t_ns: int = 0) -> None:
        """v1 had no /robot_description (its URDF was an attachment only)."""
