"""Reading a session log, complete, truncated or corrupt.

A session killed mid-run leaves an MCAP file without its summary and footer, whose
last chunk was never written. :func:`read_log` streams the records and stops at the
first one that is incomplete, so every complete chunk is read; ``SessionLog.truncated``
then says so (also for a file cut inside its summary, footer or closing magic).

A damaged file is another matter: a chunk whose CRC, size or compression fails while
its record is complete (its length is known) is skipped and reading goes on with the
next record, so one bad byte costs one chunk, not the rest of the file.
``SessionLog.corrupt`` says so, with the number of chunks (``corrupt_chunks``) and,
from the message indexes that follow them, of messages (``skipped_messages``) lost.
A record length that points past the end of a file that does end in a footer is
corruption too (the data section after it cannot be read), not truncation.

The reader walks the records itself (the ``mcap`` package's readers raise on a
truncated file without yielding a message) and unpacks the message records of each
chunk with ``struct``; the few other records it needs (schemas, channels, metadata,
attachments) it reads with the ``mcap`` package's own record classes. Messages stay
the bytes they were written as, packed per topic (:class:`~exo_hil.log.messages.
Messages`: no Python object per message): the channel modules of :mod:`exo_hil.log`
decode them, each its own topic.

A log carries its format version in its ``exo_hil.log`` metadata record (written
before any message); a log of another version (or a version 1 log, which has none)
is refused with one line naming it.
"""

from __future__ import annotations

import io
import os
import struct
import zlib
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any, Protocol

from mcap.data_stream import ReadDataStream
from mcap.records import Attachment, Channel, Metadata, Schema, Statistics

from exo_hil.errors import UnreadableLogError
from exo_hil.log.messages import Messages, Packed, as_messages

#: the format version of the logs this exo-hil writes and reads
FORMAT_VERSION = "2"
#: the metadata record that holds it
FORMAT_METADATA = "exo_hil.log"

_MAGIC = b"\x89MCAP0\r\n"
_RECORD = struct.Struct("<BQ")
_CHUNK_HEAD = struct.Struct("<QQQI")  # start, end, uncompressed size, uncompressed crc
_MESSAGE_HEAD = struct.Struct("<HIQQ")  # channel id, sequence, log time, publish time
_OP_FOOTER, _OP_SCHEMA, _OP_CHANNEL, _OP_MESSAGE, _OP_CHUNK = 0x02, 0x03, 0x04, 0x05, 0x06
_OP_MESSAGE_INDEX, _OP_ATTACHMENT, _OP_STATISTICS = 0x07, 0x09, 0x0B
_OP_METADATA, _OP_DATA_END = 0x0C, 0x0F
_FOOTER_RECORD = 1 + 8 + 20  # opcode, length, summary start, summary offset start, crc


#: the length field of a record its writer has not finished (foxglove-sdk writes the
#: chunk's length when it ends it): a killed writer leaves it in the file
_OPEN_LENGTH = 0xFFFF_FFFF_FFFF_FFFF
_NAMES = {0x06: "chunk", 0x09: "attachment"}


class _Truncated(Exception):
    """The file ends inside a record."""


class _ReaderFailed(Exception):
    """A :class:`TopicReader` raised (its error is the cause): not the file's fault."""


class _Corrupt(Exception):
    """A record that is complete but does not parse or fails its check."""


@dataclass
class SessionLog:
    """The content of one session log (messages decoded from JSON on first use)."""

    path: Path
    truncated: bool = False
    truncation_reason: str = ""
    #: some complete records failed their checks (CRC, size, decompression, layout)
    corrupt: bool = False
    corruption_reason: str = ""  #: what failed first
    corrupt_chunks: int = 0  #: chunks skipped
    corrupt_records: int = 0  #: other records skipped (channels, metadata, ...)
    #: messages in the skipped chunks (from their message indexes); None: not known
    skipped_messages: int | None = 0
    metadata: dict[str, dict[str, str]] = field(default_factory=dict)
    attachments: dict[str, bytes] = field(default_factory=dict)
    #: per topic: (schema name, schema encoding, message encoding) of its channel
    channels: dict[str, tuple[str, str, str]] = field(default_factory=dict)
    #: messages per topic that did not decode (skipped by the channel's reader)
    undecodable: dict[str, int] = field(default_factory=dict)
    #: what readers derived from the messages, to share (e.g. the decoded frames)
    cache: dict[str, Any] = field(default_factory=dict, repr=False)
    _raw: dict[str, Sequence[tuple[int, bytes]]] = field(default_factory=dict, repr=False)
    #: topics decoded batch by batch as the log was read (:func:`read_log`'s
    #: ``readers``): their messages are not kept; per topic, how many there were
    _streamed: dict[str, int] = field(default_factory=dict, repr=False)
    #: the first message of each streamed topic
    _first: dict[str, tuple[int, bytes]] = field(default_factory=dict, repr=False)

    @property
    def corruption(self) -> str:
        """One line on what corruption cost ("" when the log is not corrupt)."""
        if not self.corrupt:
            return ""
        parts = []
        if self.corrupt_chunks:
            lost = (
                f"{self.skipped_messages} messages"
                if self.skipped_messages is not None
                else "an unknown number of messages"
            )
            parts.append(f"{self.corrupt_chunks} chunk(s) skipped ({lost})")
        if self.corrupt_records:
            parts.append(f"{self.corrupt_records} other record(s) skipped")
        parts.append(f"first failure: {self.corruption_reason}")
        return "; ".join(parts)

    @property
    def topics(self) -> list[str]:
        """The topics that have messages."""
        return [t for t, msgs in self._raw.items() if msgs or self._streamed.get(t)]

    def streamed(self, topic: str) -> bool:
        """Whether ``topic`` was decoded as the log was read, its messages not kept."""
        return topic in self._streamed

    def count(self, topic: str) -> int:
        """The messages of ``topic``."""
        return self._streamed.get(topic, 0) + len(self._raw.get(topic, ()))

    def first(self, topic: str) -> tuple[int, bytes] | None:
        """``(log_time_ns, serialised message)`` of the first message of ``topic``
        (None: it has none), also of a streamed topic."""
        if topic in self._first:
            return self._first[topic]
        raw = self._raw.get(topic)
        return raw[0] if raw else None

    def raw(self, topic: str) -> Sequence[tuple[int, bytes]]:
        """``(log_time_ns, serialised message)`` pairs of ``topic``, in log order
        (``ValueError`` for a streamed topic: its readers have what it held)."""
        if topic in self._streamed:
            raise ValueError(
                f"{topic}: its messages were decoded as the log was read and not kept"
                " (read_log's readers)"
            )
        return self._raw.get(topic) or Messages()

    def packed(self, topic: str) -> Packed:
        """The messages of ``topic`` as arrays (:meth:`Messages.packed
        <exo_hil.log.messages.Messages.packed>`): what the columnar readers read."""
        return as_messages(self.raw(topic)).packed()

    def decoded(
        self, topic: str, cls: Any, *, count: bool = True, reverse: bool = False
    ) -> Iterator[tuple[int, Any]]:
        """``(log_time_ns, message)`` of every message of ``topic`` that ``cls`` (a
        protobuf message class) decodes, in log order (``reverse``: last first). A
        damaged message is skipped and, with ``count``, counted in :attr:`undecodable`
        as it is reached (the one place every channel's reader does this)."""
        raw = self.raw(topic)
        for t_ns, data in reversed(raw) if reverse else raw:
            try:
                msg = cls.FromString(data)
            except Exception:  # the runtime's DecodeError: a damaged message
                if count:
                    self.undecodable[topic] = self.undecodable.get(topic, 0) + 1
                continue
            yield t_ns, msg

    @property
    def format_version(self) -> str:
        """The log's format version (``"1"`` for a log without the version record;
        another tool's MCAP, without exo-hil's metadata, is read as it is)."""
        return self.metadata.get(FORMAT_METADATA, {}).get("format_version", "1")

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


class TopicReader(Protocol):
    """Decodes the messages of one topic batch by batch as :func:`read_log` reads the
    log, so that they are not all held (the readers of the channel modules)."""

    def feed(self, messages: Packed) -> None:
        """Decode the next messages of the topic (in log order; views of buffers that
        are reused after the call: keep copies only)."""

    def finish(self) -> None:
        """The last batch was fed: keep the result where the channel's reader finds it
        (``log.cache``)."""


class Skipped:
    """The :class:`TopicReader` of a topic a reader of the log does not need: its
    messages are counted (:meth:`SessionLog.count`), and neither kept nor decoded."""

    def __init__(self, log: SessionLog) -> None:
        del log

    def feed(self, messages: Packed) -> None:
        """Nothing to decode."""

    def finish(self) -> None:
        """Nothing to keep."""


#: what a streamed topic's messages are decoded in: a batch's payload bytes at most
#: (a chunk's worth more), so a long log costs its decoded columns, not its messages
BATCH_BYTES = 32 << 20


def read_log(
    path: str | os.PathLike[str],
    topics: Iterable[str] | None = None,
    *,
    readers: Mapping[str, Callable[[SessionLog], TopicReader]] | None = None,
    batch_bytes: int = BATCH_BYTES,
) -> SessionLog:
    """Read every complete record of an MCAP session log (only ``topics``, if given).

    ``readers``: per topic, what makes the :class:`TopicReader` of the log that its
    messages are fed to, batch by batch, as the file is read; they are not kept
    (:meth:`SessionLog.raw` refuses the topic; :meth:`SessionLog.first` has its first
    message). A report reads its largest topics this way (``docs/log.md``, Memory)."""
    p = Path(path)
    try:
        f = open(p, "rb")  # noqa: SIM115 - closed below
    except OSError as err:
        reason = err.strerror or err
        raise UnreadableLogError(f"{p}: cannot open the session log: {reason}") from err
    out = SessionLog(path=p)
    wanted = None if topics is None else set(topics)
    channels: dict[int, Messages] = {}
    streams = {t: make(out) for t, make in (readers or {}).items()}
    out._streamed = dict.fromkeys(streams, 0)

    def feed(topic: str, reader: TopicReader) -> None:
        messages = out._raw.get(topic)
        if not isinstance(messages, Messages) or not messages:
            return
        if topic not in out._first:
            out._first[topic] = messages[0]
        out._streamed[topic] += len(messages)
        try:
            reader.feed(messages.packed())
        except Exception as err:  # the reader's failure, not the file's: not corruption
            raise _ReaderFailed from err
        messages.clear()

    def flush(*, last: bool = False) -> None:
        for topic, reader in streams.items():
            messages = out._raw.get(topic)
            if isinstance(messages, Messages) and (last or messages.nbytes >= batch_bytes):
                feed(topic, reader)

    finished = data_end = False
    stats: Statistics | None = None
    with f:
        size = os.fstat(f.fileno()).st_size

        schemas: dict[int, tuple[str, str]] = {}

        def on_channel(body: bytes, opcode: int = _OP_CHANNEL) -> None:
            stream = ReadDataStream(io.BytesIO(body))
            if opcode == _OP_SCHEMA:
                schema = Schema.read(stream)
                schemas[schema.id] = (schema.name, schema.encoding)
                return
            ch = Channel.read(stream)
            name, encoding = schemas.get(ch.schema_id, ("", ""))
            out.channels[ch.topic] = (name, encoding, ch.message_encoding)
            if wanted is None or ch.topic in wanted:
                sink = out._raw.get(ch.topic)
                if not isinstance(sink, Messages):
                    sink = out._raw[ch.topic] = Messages()
                channels[ch.id] = sink

        def corrupt(what: str, err: Exception) -> None:
            if not out.corrupt:
                out.corrupt = True
                out.corruption_reason = f"{what}: {type(err).__name__}: {err}"

        magic = f.read(len(_MAGIC))
        if magic != _MAGIC:
            if magic and _MAGIC.startswith(magic):
                raise UnreadableLogError(
                    f"{p}: truncated session log: the file ends after {len(magic)} bytes, "
                    "inside the MCAP magic"
                )
            raise UnreadableLogError(
                f"{p}: not an exo-hil MCAP session log (expected the MCAP magic at its start)"
            )
        skipping = indexed = False  # after a skipped chunk: count its indexed messages
        try:
            for offset, opcode, body in _records(f, size):
                if opcode == _OP_MESSAGE_INDEX:
                    if skipping:
                        indexed = True
                        _count_index(out, body)
                    continue
                if skipping and not indexed:
                    out.skipped_messages = None  # a skipped chunk without an index
                skipping = False
                try:
                    if opcode == _OP_CHUNK:
                        _read_chunk(body, channels, on_channel)
                        if streams:
                            flush()
                    elif opcode == _OP_MESSAGE:
                        _read_messages(body, channels, on_channel, single=True)
                    elif opcode in (_OP_CHANNEL, _OP_SCHEMA):
                        on_channel(body, opcode)
                    elif opcode == _OP_METADATA:
                        md = Metadata.read(ReadDataStream(io.BytesIO(body)))
                        out.metadata[md.name] = dict(md.metadata)
                    elif opcode == _OP_ATTACHMENT:
                        att = Attachment.read(ReadDataStream(io.BytesIO(body)))
                        out.attachments[att.name] = bytes(att.data)
                    elif opcode == _OP_DATA_END:
                        data_end = True  # the summary follows: read on to the footer
                    elif opcode == _OP_STATISTICS:
                        stats = Statistics.read(ReadDataStream(io.BytesIO(body)))
                    elif opcode == _OP_FOOTER:
                        if len(body) != _FOOTER_RECORD - _RECORD.size:
                            raise _Corrupt(f"a footer record of {len(body)} bytes")
                        tail = f.read(len(_MAGIC) + 1)
                        if tail == _MAGIC:
                            finished = True
                            break
                        if len(tail) < len(_MAGIC) and _MAGIC.startswith(tail):
                            raise _Truncated(
                                f"the file ends inside its closing magic ({len(tail)} of "
                                f"{len(_MAGIC)} bytes)"
                            )
                        f.seek(offset + _RECORD.size + len(body))
                        raise _Corrupt("a footer record that is not at the end of the file")
                except (_Truncated, _ReaderFailed):
                    raise
                except Exception as err:  # a bad CRC or size, a decompressor error, ...
                    if opcode == _OP_CHUNK:
                        out.corrupt_chunks += 1
                        skipping, indexed = True, False
                        corrupt(f"chunk at byte {offset}", err)
                    else:
                        out.corrupt_records += 1
                        corrupt(f"record 0x{opcode:02X} at byte {offset}", err)
        except _Truncated as err:
            if _ends_in_footer(f, size):  # a complete file: a record's length is corrupt
                corrupt("the data section", err)
                out.corrupt_records += 1
                out.corruption_reason += "; the records after it were not read"
                out.skipped_messages = None
                finished = True
            else:
                out.truncated = True
                out.truncation_reason = str(err)
        except _ReaderFailed as err:
            raise err.__cause__ from None  # type: ignore[misc]
        except Exception as err:  # a read error
            out.truncated = True
            out.truncation_reason = f"{type(err).__name__}: {err}"
        if skipping and not indexed:
            out.skipped_messages = None
    try:
        flush(last=True)
    except _ReaderFailed as err:
        raise err.__cause__ from None  # type: ignore[misc]
    for reader in streams.values():
        reader.finish()
    if not finished and not out.truncated:
        out.truncated = True
        out.truncation_reason = "no footer (the writer did not finish)"
    if out.truncated and data_end:
        out.truncation_reason += " (in the summary, after the data section)"
    if stats is not None and wanted is None:  # the writer's count of messages is known
        missing = stats.message_count - sum(out.count(topic) for topic in out._raw)
        if missing > 0:
            if not out.corrupt:
                out.corrupt = True
                out.corruption_reason = (
                    f"the log's statistics count {stats.message_count} messages; "
                    f"{missing} of them were not found"
                )
            out.skipped_messages = missing
    if not out.channels and (out.truncated or not out.metadata):
        if out.truncated:
            raise UnreadableLogError(
                f"{p}: truncated session log: the file ends after {size} bytes, before its "
                "first channel (no channels found)"
            )
        raise UnreadableLogError(f"{p}: not an exo-hil MCAP session log (no channels found)")
    exo_hil_log = FORMAT_METADATA in out.metadata or "exo_hil.config" in out.metadata
    if exo_hil_log and out.format_version != FORMAT_VERSION:
        raise UnreadableLogError(
            f"{p}: session log format version {out.format_version}; this exo-hil reads"
            f" format version {FORMAT_VERSION} only (record the session again, or read it"
            " with the exo-hil that wrote it)"
        )
    return out


def _count_index(out: SessionLog, body: bytes) -> None:
    """Add the entries of a MessageIndex record's body to ``out.skipped_messages``."""
    if out.skipped_messages is None:
        return
    try:
        (n,) = struct.unpack_from("<I", body, 2)  # after the channel id: entries' bytes
    except struct.error:
        out.skipped_messages = None
    else:
        out.skipped_messages += n // 16  # (log time, offset) per message


def _ends_in_footer(f: IO[bytes], size: int) -> bool:
    """Whether the file ends in a footer record and the closing magic."""
    if size < len(_MAGIC) + _FOOTER_RECORD + len(_MAGIC):
        return False
    f.seek(size - len(_MAGIC) - _FOOTER_RECORD)
    tail = f.read()
    return tail[-len(_MAGIC) :] == _MAGIC and _RECORD.unpack_from(tail, 0) == (
        _OP_FOOTER,
        _FOOTER_RECORD - _RECORD.size,
    )


def _records(f: IO[bytes], size: int) -> Iterable[tuple[int, int, bytes]]:
    """(offset, opcode, body) of every complete record from here; _Truncated at a
    partial one (a length past the end of the file is not read)."""
    read = f.read
    head_size = _RECORD.size
    offset = f.tell()
    while True:
        head = read(head_size)
        if not head:
            return
        if len(head) < head_size:
            raise _Truncated(f"the file ends inside a record header ({len(head)} bytes)")
        opcode, length = _RECORD.unpack(head)
        left = size - offset - head_size
        if length == _OPEN_LENGTH:  # a writer killed while this record was open
            raise _Truncated(
                f"the file ends inside an open {_NAMES.get(opcode, f'record 0x{opcode:02X}')}"
                f" at byte {offset}, its length never written: the writer was stopped"
            )
        if length > left:
            raise _Truncated(
                f"the file ends inside a record (opcode 0x{opcode:02X} at byte {offset}, "
                f"{max(left, 0)} of {length} bytes)"
            )
        body = read(length)
        if len(body) < length:
            raise _Truncated(
                f"the file ends inside a record (opcode 0x{opcode:02X} at byte {offset}, "
                f"{len(body)} of {length} bytes)"
            )
        yield offset, opcode, body
        offset += head_size + length


def _read_chunk(
    body: bytes,
    channels: dict[int, Messages],
    on_channel: Callable[[bytes, int], None],
) -> None:
    _, _, size, crc = _CHUNK_HEAD.unpack_from(body, 0)
    pos = _CHUNK_HEAD.size
    (n,) = struct.unpack_from("<I", body, pos)
    compression = body[pos + 4 : pos + 4 + n].decode()
    pos += 4 + n
    (n,) = struct.unpack_from("<Q", body, pos)
    data = body[pos + 8 : pos + 8 + n]
    if compression == "zstd":
        import zstandard

        data = zstandard.ZstdDecompressor().decompress(data, max_output_size=size)
    elif compression == "lz4":
        import lz4.frame

        data = lz4.frame.decompress(data)
    elif compression:
        raise _Corrupt(f"unknown chunk compression {compression!r}")
    if len(data) != size or (crc and zlib.crc32(data) != crc):
        raise _Corrupt("the chunk does not match its size or CRC")
    sinks = [(sink, len(sink)) for sink in channels.values()]
    try:
        _read_messages(data, channels, on_channel, single=False)
    except Exception:  # keep none of a chunk that does not parse
        for sink, n in sinks:
            sink.truncate(n)
        raise


def _read_messages(
    data: bytes,
    channels: dict[int, Messages],
    on_channel: Callable[[bytes, int], None],
    *,
    single: bool,
) -> None:
    """Collect the message records of a chunk's records (or of one message body)."""
    unpack_msg = _MESSAGE_HEAD.unpack_from
    fields = _MESSAGE_HEAD.size
    if single:  # a bare Message record's body outside any chunk
        cid, _, log_time, _ = unpack_msg(data, 0)
        sink = channels.get(cid)
        if sink is not None:
            sink.append(log_time, data[fields:])
        return
    unpack_head = _RECORD.unpack_from
    view = memoryview(data)
    # per topic, the times and payloads (views of ``data``) of its messages: copied
    # into its buffers after the walk, once per payload length (a channel defined
    # inside the chunk takes the messages after its definition, as the walk meets them)
    found: dict[int, tuple[Messages, list[int], list[memoryview]]] = {}
    pos, end = 0, len(data)
    while pos < end:
        opcode, length = unpack_head(data, pos)
        pos += 9
        if opcode == _OP_MESSAGE:
            cid, _, log_time, _ = unpack_msg(data, pos)
            sink = channels.get(cid)
            if sink is not None:
                got = found.get(id(sink))
                if got is None:
                    got = found[id(sink)] = (sink, [], [])
                got[1].append(log_time)
                got[2].append(view[pos + fields : pos + length])
        elif opcode in (_OP_CHANNEL, _OP_SCHEMA):  # writers may put these inside chunks
            on_channel(data[pos : pos + length], opcode)
        pos += length
    for sink, t_ns, payloads in found.values():
        sink.extend(t_ns, payloads)
