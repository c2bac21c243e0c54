"""Crashes and truncation: a killed session loses at most its open chunk, and the
audit of a truncated log is INCOMPLETE (exit 3), never PASS (#15 item 6, #19 item 5)."""

from __future__ import annotations

import os
import signal
import struct
import subprocess
import sys
import time
from pathlib import Path

import pytest
import zstandard
from click.testing import CliRunner
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from exo_hil.cli.main import cli
from exo_hil.errors import UnreadableLogError
from exo_hil.log import controller as controller_channel
from exo_hil.log import timing as timing_channel
from exo_hil.log.file import read_log
from exo_hil.report.analysis import analyze
from exo_hil.runtime.session import SessionResult
from tests.log.conftest import killed_writer

CHUNK = 65536
_PLACEHOLDER = 0xFFFF_FFFF_FFFF_FFFF


def _records(data: bytes) -> list[tuple[int, int, int]]:
    """(offset, opcode, length) of the top-level records, up to the first one that
    does not fit in the file."""
    out, pos = [], 8
    while pos + 9 <= len(data):
        opcode, length = struct.unpack_from("<BQ", data, pos)
        out.append((pos, opcode, length))
        if length > len(data) - pos - 9:
            break
        pos += 9 + length
    return out


def _open_chunk_messages(data: bytes, offset: int) -> bytes:
    """What the killed writer's open chunk holds: its records, decompressed as far as
    the file goes (the chunk's header: times, size, CRC, compression, records length)."""
    pos = offset + 9 + 8 + 8 + 8 + 4
    (n,) = struct.unpack_from("<I", data, pos)
    compression = data[pos + 4 : pos + 4 + n]
    pos += 4 + n + 8
    assert compression == b"zstd"
    out = zstandard.ZstdDecompressor().decompressobj()
    try:
        return out.decompress(data[pos:])
    except zstandard.ZstdError:  # pragma: no cover - a cut inside a zstd block header
        return b""


def _message_cycles(chunk: bytes, channel_id: int) -> list[int]:
    """The ``/timing`` cycles of a chunk's complete message records on ``channel_id``."""
    cycles, pos = [], 0
    while pos + 9 <= len(chunk):
        opcode, length = struct.unpack_from("<BQ", chunk, pos)
        if pos + 9 + length > len(chunk):
            break
        if opcode == 0x05:
            (cid,) = struct.unpack_from("<H", chunk, pos + 9)
            if cid == channel_id:
                body = chunk[pos + 9 + 22 : pos + 9 + length]
                cycles.append(_timing(body))
        pos += 9 + length
    return cycles


def _timing(body: bytes) -> int:
    m = timing_channel.message_class(timing_channel.SCHEMA_NAME, timing_channel.schema_data())
    return int(m.FromString(body).cycle)


def test_a_sigkilled_session_loses_at_most_its_open_chunk(tmp_path: Path) -> None:
    log = tmp_path / "killed.mcap"
    env = dict(os.environ, EXOHIL_VBUS_DIR=str(tmp_path))
    proc = subprocess.Popen(
        [sys.executable, "-m", "exo_hil", "run", "--sim", "inprocess", "--duration", "60",
         "--log", str(log), "--bus", "vcankill"],
        env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
    )  # fmt: skip
    try:
        deadline = time.monotonic() + 120
        while (not log.exists() or log.stat().st_size < 600_000) and time.monotonic() < deadline:
            assert proc.poll() is None, "the session ended before it was killed"
            time.sleep(0.05)
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=30)
    assert proc.returncode == -signal.SIGKILL
    data = log.read_bytes()
    records = _records(data)
    offset, opcode, length = records[-1]
    session = read_log(log)
    assert session.truncated and not session.corrupt
    cycles = [int(c) for c in timing_channel.read(session).cycle]
    assert cycles == list(range(cycles[0], cycles[0] + len(cycles)))  # a prefix, no gap
    if opcode == 0x07:  # killed between two chunks, in or after the message indexes
        # of the last one: no chunk was open, every message written is read
        assert "open chunk" not in session.truncation_reason, session.truncation_reason
    else:
        # the writer's open chunk: its record header still holds the placeholder length
        assert opcode == 0x06 and length == _PLACEHOLDER, (opcode, length)
        # said in words, not as the placeholder's 18 446 744 073 709 551 615 bytes
        assert "open chunk" in session.truncation_reason, session.truncation_reason
        assert str(_PLACEHOLDER) not in session.truncation_reason
        # what was lost is the open chunk: at most 64 KiB of message records, and it
        # starts right where the complete chunks end
        lost = _open_chunk_messages(data, offset)
        assert len(lost) <= CHUNK
        timing_id = next(cid for cid, sink in _channel_ids(session).items() if sink == "/timing")
        tail = _message_cycles(lost, timing_id)
        if tail:
            assert tail[0] == cycles[-1] + 1
    # report: reads every complete chunk, says truncated, no verdict (exit 3)
    run = CliRunner().invoke(cli, ["report", "--no-plots", str(log)])
    assert run.exit_code == 3, run.output
    assert "is truncated" in run.output and "INCOMPLETE" in run.output
    analysis = analyze(read_log(log))
    assert analysis.verdict == "INCOMPLETE" and analysis.commands > 0
    assert analysis.samples == controller_channel.read(session).phase.count("run")


def _channel_ids(session: object) -> dict[int, str]:
    """Channel ids of the log's topics, from its Channel records."""
    from mcap.data_stream import ReadDataStream
    from mcap.records import Channel

    out: dict[int, str] = {}
    data = Path(session.path).read_bytes()  # type: ignore[attr-defined]
    for offset, opcode, length in _records(data):
        if opcode != 0x06 or length == _PLACEHOLDER:
            continue
        body = data[offset + 9 : offset + 9 + length]
        (n,) = struct.unpack_from("<I", body, 28)
        pos = 32 + n
        (size,) = struct.unpack_from("<Q", body, pos)
        chunk = zstandard.ZstdDecompressor().decompress(
            body[pos + 8 : pos + 8 + size], max_output_size=CHUNK * 4
        )
        p = 0
        while p < len(chunk):
            op, ln = struct.unpack_from("<BQ", chunk, p)
            if op == 0x04:
                import io

                ch = Channel.read(ReadDataStream(io.BytesIO(chunk[p + 9 : p + 9 + ln])))
                out[ch.id] = ch.topic
            p += 9 + ln
    return out


def test_a_killed_writer_keeps_every_complete_chunk(tmp_path: Path) -> None:
    path = tmp_path / "k.mcap"
    killed_writer(path, 3000)
    session = read_log(path)
    assert session.truncated and "open chunk" in session.truncation_reason
    cycles = [int(c) for c in timing_channel.read(session).cycle]
    assert cycles == list(range(len(cycles)))
    assert 3000 - len(cycles) < 60  # a 4 KiB chunk holds a few dozen cycles
    assert session.metadata["exo_hil.config"]["name"] == "t"


@pytest.fixture(scope="module")
def complete_log(default_log: tuple[Path, SessionResult]) -> Path:
    return default_log[0]


@settings(
    max_examples=25, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
@given(cut=st.floats(0.0, 0.9999))
def test_a_log_cut_at_any_byte_never_passes(
    complete_log: Path, tmp_path_factory: pytest.TempPathFactory, cut: float
) -> None:
    data = complete_log.read_bytes()
    part = tmp_path_factory.mktemp("cut") / "part.mcap"
    part.write_bytes(data[: int(len(data) * cut)])
    try:
        session = read_log(part)
    except UnreadableLogError as err:  # cut before the first channel: one line
        assert "truncated" in str(err) or "not an exo-hil" in str(err)
        assert "\n" not in str(err)
        return
    assert session.truncated
    try:
        verdict = analyze(session, keep_series=False).verdict
    except UnreadableLogError as err:  # cut before the config's metadata record
        assert "carries no configuration" in str(err)
        return
    assert verdict in ("INCOMPLETE", "NO DATA")


def test_a_log_cut_short_exits_3_in_report(complete_log: Path, tmp_path: Path) -> None:
    data = complete_log.read_bytes()
    part = tmp_path / "cut.mcap"
    part.write_bytes(data[: len(data) * 2 // 3])
    run = CliRunner().invoke(cli, ["report", "--no-plots", str(part)])
    assert run.exit_code == 3, run.output
    assert "-> INCOMPLETE" in run.output
    assert "truncated" in run.output
