"""The session-log reader: same content as the mcap package's reader, truncation, bad data."""

from __future__ import annotations

import base64
import json
from pathlib import Path

import can
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from mcap.reader import make_reader
from mcap.records import Message
from mcap.stream_reader import StreamReader

from exo_hil.errors import LogFileError
from exo_hil.report.frames import log_frames
from exo_hil.report.logfile import SessionLog, read_log
from exo_hil.runtime.recorder import SessionRecorder


def _write(path: Path, *, reference: bool, cycles: int = 300, finish: bool = True) -> None:
    rec = SessionRecorder(
        path, ["a", "b"], chunk_size=2048, clock_ns=lambda: 7, reference_writer=reference
    )
    rec.add_metadata("exo_hil.config", {"name": "t", "toml": "name = 't'\n"})
    rec.add_attachment("x.dbc", "text/plain", b'VERSION ""')
    for i in range(cycles):
        rec.on_message_received(can.Message(arbitration_id=0x181, data=bytes([i % 256] * 8)))
        rec.joint_state("/joint_states", 7 + i, [0.1 * i, 0.2], [1.0, 2.0], [0.0, 0.5])
        rec.record("/controller", 7 + i, {"cycle": i, "info": {"psi1": [1.0, 2.0]}})
    if finish:
        rec.close()
    else:
        rec._file.flush()


def _library(path: Path) -> dict[str, list[tuple[int, dict[str, object]]]]:
    """The messages as the mcap package's own stream reader sees them."""
    topics: dict[int, str] = {}
    out: dict[str, list[tuple[int, dict[str, object]]]] = {}
    with path.open("rb") as f:
        try:
            for r in StreamReader(f).records:
                if hasattr(r, "topic") and hasattr(r, "message_encoding"):
                    topics[r.id] = r.topic
                elif isinstance(r, Message):
                    out.setdefault(topics[r.channel_id], []).append(
                        (r.log_time, json.loads(r.data))
                    )
        except Exception:
            pass
    return out


@pytest.mark.parametrize("reference", [False, True], ids=["lean-writer", "mcap-writer"])
def test_reader_sees_what_the_mcap_library_sees(tmp_path: Path, reference: bool) -> None:
    # the mcap package's own Writer puts channel records inside the chunks
    path = tmp_path / "s.mcap"
    _write(path, reference=reference)
    log = read_log(path)
    assert not log.truncated
    expected = _library(path)
    assert set(log.topics) == set(expected)
    for topic, msgs in expected.items():
        assert log.messages(topic) == msgs
    assert log.metadata["exo_hil.config"]["name"] == "t"
    assert log.attachments["x.dbc"] == b'VERSION ""'
    with path.open("rb") as f:  # and the file is still a standard, indexed MCAP
        assert sum(1 for _ in make_reader(f).iter_messages()) == 900


def test_only_the_topics_asked_for_are_kept(tmp_path: Path) -> None:
    path = tmp_path / "s.mcap"
    _write(path, reference=False)
    log = read_log(path, topics=["/controller"])
    assert log.topics == ["/controller"]
    assert log.messages("/can") == []
    assert [m["cycle"] for _, m in log.messages("/controller")] == list(range(300))


@settings(max_examples=40, deadline=None)
@given(cut=st.floats(0.02, 0.999))
def test_a_log_cut_anywhere_reads_as_a_truncated_prefix(
    tmp_path_factory: pytest.TempPathFactory, cut: float
) -> None:
    d = tmp_path_factory.mktemp("cut")
    full = d / "full.mcap"
    _write(full, reference=False, cycles=600, finish=False)  # a killed writer: no footer
    data = full.read_bytes()
    part = d / "part.mcap"
    part.write_bytes(data[: max(8, int(len(data) * cut))])
    try:
        log = read_log(part)
    except LogFileError as err:  # cut before the first channel record
        assert "no channels" in str(err)
        return
    assert log.truncated and log.truncation_reason
    cycles = [m["cycle"] for _, m in log.messages("/controller")]
    assert cycles == list(range(len(cycles)))  # a prefix, in order, nothing invented


def test_non_json_messages_are_counted_and_skipped(tmp_path: Path) -> None:
    path = tmp_path / "bad.mcap"
    rec = SessionRecorder(path, ["a"], clock_ns=lambda: 1)
    rec.record("/timing", 1, {"cycle": 0})
    rec._write("/timing", 2, "not json")
    rec._write("/timing", 3, "[1, 2]")
    rec.record("/timing", 4, {"cycle": 3})
    rec.close()
    log = read_log(path)
    assert [m["cycle"] for _, m in log.messages("/timing")] == [0, 3]
    assert log.undecodable == {"/timing": 2}


def test_a_file_that_is_not_mcap_is_refused_in_one_line(tmp_path: Path) -> None:
    path = tmp_path / "x.mcap"
    path.write_bytes(b"hello, this is not a log")
    with pytest.raises(LogFileError, match="not an exo-hil MCAP session log"):
        read_log(path)
    with pytest.raises(LogFileError, match="cannot open"):
        read_log(tmp_path / "missing.mcap")


def _frames_via_json(log: SessionLog) -> list[tuple[str, tuple[object, ...]]]:
    out = []
    for t_ns, rec in log.messages("/can"):
        data = base64.b64decode(rec["data"])
        flags = tuple(rec.get(k, False) for k in ("extended", "fd", "brs", "error"))
        key = (t_ns * 1e-9, rec["id"], *flags, data)
        out.append((rec["dir"], key))
    return out


def _key(m: can.Message) -> tuple[object, ...]:
    flags = (m.is_extended_id, m.is_fd, m.bitrate_switch, m.is_error_frame)
    return (m.timestamp, m.arbitration_id, *flags, bytes(m.data))


@pytest.mark.parametrize("foreign", [False, True], ids=["our-layout", "foreign-layout"])
def test_log_frames_fast_path_equals_the_json_parse(tmp_path: Path, foreign: bool) -> None:
    path = tmp_path / "f.mcap"
    rec = SessionRecorder(path, ["a"], clock_ns=lambda: 1_234_567_890_123)
    frames = [
        can.Message(arbitration_id=0x181, data=bytes(range(16)), is_fd=True, bitrate_switch=True),
        can.Message(arbitration_id=0x080, data=b"\x01\x02", is_rx=False),
        can.Message(arbitration_id=0x1ABCDE, data=b"", is_extended_id=True),
        can.Message(arbitration_id=0, is_error_frame=True),
    ] * 50
    for f in frames:
        rec.on_message_received(f)
    if foreign:  # a record another tool wrote: other key order, spaces
        rec._write(
            "/can",
            5,
            '{"dir": "rx", "data": "AAE=", "id": 385, "dlc": 2, '
            '"timestamp": {"sec": 0, "nsec": 5}}',
        )
    rec.close()
    log = read_log(path)
    got = [(d, _key(m)) for d, m in log_frames(log)]
    assert got == _frames_via_json(log)
    assert len(got) == len(frames) + foreign
    assert [d for d, _ in got[:4]] == ["rx", "tx", "rx", "rx"]
    if foreign:
        assert got[-1] == ("rx", (5e-9, 385, False, False, False, False, b"\x00\x01"))


def test_last_message_of_a_topic_skips_undecodable_ones(tmp_path: Path) -> None:
    path = tmp_path / "l.mcap"
    rec = SessionRecorder(path, ["a"], clock_ns=lambda: 1)
    for i in range(5):
        rec.record("/drives", i, {"cycle": i})
    rec._write("/drives", 9, "garbage")
    rec.close()
    log = read_log(path)
    assert log.last("/drives") == (4, {"timestamp": {"sec": 0, "nsec": 4}, "cycle": 4})
    assert log.last("/timing") is None
    assert log.last("/drives") == log.messages("/drives")[-1]
