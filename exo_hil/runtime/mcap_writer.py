"""A lean MCAP writer for the session log's hot path.

The ``mcap`` package's ``Writer`` costs ≈ 9 µs per message here (a record object, a
stream builder and statistics per call); a session writes a dozen messages per 1 ms
cycle. This writer appends each message record to the open chunk with one
``struct.pack`` (≈ 1 µs) and keeps the per-channel message indexes as flat lists.
Everything else -- header, schemas, channels, attachments, metadata, chunk records,
indexes, statistics, summary and footer -- is serialised with the ``mcap`` package's
own record classes, so the file layout is the library's.

Layout: Header, then schema/channel/metadata/attachment records as they come, then
per full chunk a Chunk record followed by its MessageIndex records; ``finish()``
closes the open chunk and writes DataEnd, the summary section (schemas, channels,
statistics, chunk/attachment/metadata indexes), summary offsets and the footer. A
process killed before ``finish()`` leaves every complete chunk readable by a
streaming reader; only the open chunk (at most ``chunk_size`` bytes) is lost.
"""

from __future__ import annotations

import struct
import zlib
from collections import defaultdict
from typing import IO, Any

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
