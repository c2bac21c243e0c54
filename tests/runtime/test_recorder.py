"""The MCAP recorder: the lean writer's files are standard MCAP, truncation is handled."""

from __future__ import annotations

import base64
import io
import json
import math
from pathlib import Path

import can
import numpy as np
from mcap.reader import make_reader

from exo_hil.report.logfile import read_log
from exo_hil.runtime.mcap_writer import LeanMcapWriter
from exo_hil.runtime.recorder import SCHEMAS, TOPICS, SessionRecorder


def test_lean_writer_output_is_read_by_the_mcap_library() -> None:
    buf = io.BytesIO()
    w = LeanMcapWriter(buf, chunk_size=4096)
    w.start()
    schema = w.register_schema("s", "jsonschema", b"{}")
    a = w.register_channel("/a", "json", schema)
    b = w.register_channel("/b", "json", schema)
    w.add_metadata("meta", {"k": "v"})
    w.add_attachment(1, 2, "x.txt", "text/plain", b"hello")
    for i in range(3000):
        w.add_message(a if i % 3 else b, 1000 + i, json.dumps({"i": i}).encode(), 1000 + i, i)
    w.finish()
    buf.seek(0)
    reader = make_reader(buf)
    summary = reader.get_summary()
    assert summary is not None and summary.statistics is not None
    assert summary.statistics.message_count == 3000
    assert summary.statistics.channel_message_counts == {a: 2000, b: 1000}
    assert summary.statistics.chunk_count > 1
    assert (summary.statistics.message_start_time, summary.statistics.message_end_time) == (
        1000,
        3999,
    )
    messages = [json.loads(m.data)["i"] for _, _, m in reader.iter_messages(log_time_order=True)]
    assert messages == list(range(3000))
    assert [x.name for x in reader.iter_attachments()] == ["x.txt"]
    assert next(iter(reader.iter_metadata())).metadata == {"k": "v"}
    # indexed reads use the chunk and message indexes
    only_b = list(reader.iter_messages(topics=["/b"]))
    assert len(only_b) == 1000


def _record_session(path: Path, frames: int, *, finish: bool) -> SessionRecorder:
    rec = SessionRecorder(path, ["j1", "j2"], chunk_size=4096, clock_ns=lambda: 5)
    rec.add_metadata("exo_hil.config", {"name": "t", "toml": "name = 't'\n"})
    for i in range(frames):
        msg = can.Message(arbitration_id=0x181, data=bytes([i % 256] * 16), is_fd=True)
        rec.on_message_received(msg)
        rec.joint_state("/joint_states", 10 + i, [0.1, 0.2], [1.0, 2.0], [0.0, 0.5])
    if finish:
        rec.close()
    return rec


def test_recorder_writes_every_channel_with_json_schemas(tmp_path: Path) -> None:
    path = tmp_path / "s.mcap"
    rec = _record_session(path, 10, finish=False)
    rec.event(7, "warning", "something happened")
    rec.record("/timing", 8, {"cycle": 1, "phase": "run", "cycle_time_s": 1e-3})
    rec.close()
    reader = make_reader(path.open("rb"))
    summary = reader.get_summary()
    assert summary is not None
    topics = {c.topic: summary.schemas[c.schema_id].name for c in summary.channels.values()}
    assert topics == TOPICS
    for schema in summary.schemas.values():
        assert schema.encoding == "jsonschema"
        assert json.loads(schema.data) == SCHEMAS[schema.name]
    log = read_log(path)
    assert not log.truncated
    frame = log.messages("/can")[0][1]
    assert frame["id"] == 0x181 and frame["fd"] is True and frame["dlc"] == 16
    state = log.messages("/joint_states")[3][1]
    assert state["name"] == ["j1", "j2"] and state["velocity"] == [1.0, 2.0]
    assert log.messages("/events")[0][1]["level"] == 3


def test_a_killed_recorder_loses_at_most_its_open_chunk(tmp_path: Path) -> None:
    path = tmp_path / "killed.mcap"
    rec = _record_session(path, 2000, finish=False)
    rec._file.flush()  # what the OS has when the process dies: the complete chunks
    data = path.read_bytes()
    assert len(data) > 4096
    log = read_log(path)
    assert log.truncated
    assert log.metadata["exo_hil.config"]["name"] == "t"
    kept = len(log.messages("/can"))
    # one chunk of 4 KiB holds a few dozen of these messages
    assert 2000 - kept < 60
    assert kept > 0


def _frames() -> list[can.Message]:
    rx = can.Message(arbitration_id=0x181, data=bytes(range(16)), is_fd=True, bitrate_switch=True)
    tx = can.Message(arbitration_id=0x080, data=b"\x01\x02", is_fd=False, is_rx=False)
    ext = can.Message(arbitration_id=0x1ABCDE, data=b"", is_extended_id=True)
    err = can.Message(arbitration_id=0, is_error_frame=True)
    return [rx, tx, ext, err, rx, tx]


def _expected_can(msg: can.Message, t_ns: int) -> dict[str, object]:
    return {
        "timestamp": {"sec": t_ns // 1_000_000_000, "nsec": t_ns % 1_000_000_000},
        "id": msg.arbitration_id,
        "extended": msg.is_extended_id,
        "fd": msg.is_fd,
        "brs": msg.bitrate_switch,
        "error": msg.is_error_frame,
        "dlc": len(msg.data),
        "dir": "rx" if msg.is_rx else "tx",
        "data": base64.b64encode(bytes(msg.data)).decode(),
    }


def test_hand_serialised_records_are_the_json_of_their_fields(tmp_path: Path) -> None:
    # the hot paths format JSON by hand (cached frame heads, str() of float lists):
    # the result must parse to exactly the fields json.dumps would write
    path = tmp_path / "h.mcap"
    clock = iter(range(1_999_999_990, 2_000_000_100, 7))
    times: list[int] = []

    def now() -> int:
        times.append(next(clock))
        return times[-1]

    rec = SessionRecorder(path, ["a", "b", "c"], clock_ns=now)
    frames = _frames()
    for f in frames:
        rec.on_message_received(f)
    pos = np.array([0.1, -2.5e-7, 3.0])
    rec.joint_state("/joint_states", 11, pos, [1.0, 2.0, 1e300], np.array([0.0, -0.0, 5.5]))
    rec.joint_state("/joint_targets", 12, np.array([np.nan, np.inf, -np.inf]), pos, pos)
    rec.close()
    log = read_log(path)
    assert [m for _, m in log.messages("/can")] == [
        _expected_can(f, t) for f, t in zip(frames, times, strict=True)
    ]
    (_, st), (_, tg) = log.messages("/joint_states")[0], log.messages("/joint_targets")[0]
    assert st["position"] == pos.tolist() and st["velocity"] == [1.0, 2.0, 1e300]
    assert st["effort"] == [0.0, -0.0, 5.5] and math.copysign(1, st["effort"][1]) == -1
    assert math.isnan(tg["position"][0]) and tg["position"][1:] == [math.inf, -math.inf]


def test_lean_and_reference_writers_store_the_same_messages(tmp_path: Path) -> None:
    def record(path: Path, reference: bool) -> None:
        rec = SessionRecorder(
            path, ["a"], chunk_size=2048, clock_ns=lambda: 42, reference_writer=reference
        )
        for i in range(500):
            for f in _frames():
                rec.on_message_received(f)
            rec.joint_state("/joint_states", 42 + i, np.array([i * 0.1]), [0.0], [1.0])
            rec.record("/timing", 42 + i, {"cycle": i, "jitter_s": i * 1e-6})
        rec.close()

    record(tmp_path / "lean.mcap", False)
    record(tmp_path / "ref.mcap", True)

    def messages(path: Path) -> list[tuple[str, int, int, bytes]]:
        with path.open("rb") as f:
            reader = make_reader(f)
            return [
                (ch.topic, m.log_time, m.sequence, m.data)
                for _, ch, m in reader.iter_messages(log_time_order=False)
            ]

    lean = messages(tmp_path / "lean.mcap")
    assert len(lean) == 500 * 8
    assert lean == messages(tmp_path / "ref.mcap")
