"""Bad input to ``exo-hil export`` and ``exo-hil report``: one-line errors, non-zero
exits, nothing lost; corrupt logs told apart from truncated ones."""

from __future__ import annotations

import json
import os
import struct
from collections.abc import Callable
from pathlib import Path

import can
import numpy as np
import pytest
from click.testing import CliRunner, Result
from hypothesis import given, settings
from hypothesis import strategies as st
from mcap.writer import Writer

from exo_hil.can.codec import Codec
from exo_hil.can.messages import (
    ControlWord,
    DriveState,
    DriveStatus,
    FaultBits,
    TorqueCommand,
    TorqueSetpoint,
)
from exo_hil.cli.main import cli
from exo_hil.config import config_to_dict, dump_toml, load_config
from exo_hil.log.can import CanBatch, CanColumns
from exo_hil.report.frames import (
    can_fields,
    frame_audit,
    frame_problem,
    valid_frames,
    valid_mask,
)
from exo_hil.report.logfile import read_log
from exo_hil.runtime.recorder import SessionRecorder

CFG = load_config("example3")
CODEC = Codec.load(CFG.bus.dbc)
NODES = list(CFG.robot.node_ids)


def _session_log(
    path: Path,
    *,
    cycles: int = 60,
    commands: bool = True,
    chunk_size: int = 65536,
    controller: str | None = "mfacc",
    extra_can: tuple[tuple[int, bool, bool, bytes], ...] = (),
    step_nm: float = 0.001,
    applied: Callable[[int], float] = lambda k: 0.0,
    period_of: Callable[[int], int] = lambda k: k + 1,
) -> Path:
    """A small exo-hil session log: config, DBC, /can frames, /controller records."""
    now = [1]  # the log time of the frames: the cycle's
    rec = SessionRecorder(
        path, list(CFG.robot.joints), chunk_size=chunk_size, clock_ns=lambda: now[0]
    )
    text = dump_toml(config_to_dict(CFG))
    rec.add_metadata("exo_hil.config", {"name": CFG.name, "toml": text})
    rec.add_attachment(Path(CFG.bus.dbc).name, "text/plain", CODEC.dbc_text.encode())
    n = len(NODES)
    for k in range(cycles):
        t = now[0] = 1_000_000 * period_of(k)
        if commands:
            points = tuple(TorqueSetpoint(node, step_nm * k, ControlWord.ENABLE) for node in NODES)
            for f in CODEC.encode(TorqueCommand(k % CODEC.counter_modulus, points)):
                f.is_rx = False
                f.timestamp = t * 1e-9
                rec.on_message_received(f)
        for node in NODES:
            status = DriveStatus(
                node, 0.0, 0.0, applied(k), DriveState.ENABLED, FaultBits.NONE, 0, k % 256
            )
            f = CODEC.encode(status)[0]
            f.timestamp = t * 1e-9
            rec.on_message_received(f)
        rec.joint_state("/joint_states", t, [0.0] * n, [0.0] * n, [0.0] * n)
        rec.joint_state("/joint_targets", t, [0.0] * n, [0.0] * n, [0.0] * n)
        if controller is not None:
            rec.controller(t, k, "", controller, 0.0, {})
    if extra_can:
        rec._log_can(_can_batch(extra_can), 10**9)
    rec.close()
    return path


def _invoke(*args: str | Path) -> Result:
    return CliRunner().invoke(cli, [*map(str, args)])


def _error_line(result: Result) -> str:
    lines = [ln for ln in result.stderr.splitlines() if ln.startswith("exo-hil: error:")]
    assert len(lines) == 1, result.stderr
    assert "Traceback" not in result.output + result.stderr
    return lines[0]


@pytest.fixture(scope="module")
def good(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return _session_log(tmp_path_factory.mktemp("good") / "good.mcap", chunk_size=4096)


def _can_batch(frames: tuple[tuple[int, bool, bool, bytes], ...]) -> bytes:
    """One ``/can`` message of (id, fd, extended, payload) frames, received at 5 ns."""
    batch = CanBatch()
    for ident, fd, ext, data in frames:
        batch.add(5, ident, ext, fd, False, False, True, data)
    return batch.take()


# ---------------------------------------------------------------- 1. no data loss
def test_export_refuses_to_write_over_its_input_log(tmp_path: Path, good: Path) -> None:
    log = tmp_path / "in.mcap"
    log.write_bytes(good.read_bytes())
    before = log.read_bytes()
    os.link(log, tmp_path / "hard.mcap")
    (tmp_path / "sym.log").symlink_to(log)
    for out in (log, tmp_path / "." / "in.mcap", tmp_path / "hard.mcap", tmp_path / "sym.log"):
        for option in ("--candump", "--csv"):
            result = _invoke("export", log, option, out)
            assert result.exit_code == 2, result.output
            assert "is the input log" in _error_line(result)
    assert log.read_bytes() == before


def test_export_refuses_one_file_for_both_outputs(tmp_path: Path, good: Path) -> None:
    same = tmp_path / "same.log"
    result = _invoke("export", good, "--candump", same, "--csv", tmp_path / "x" / ".." / "same.log")
    assert result.exit_code == 2
    assert "is the --csv file" in _error_line(result)
    assert not same.exists()


# ---------------------------------------------------------- 2. unwritable outputs
def test_export_to_a_path_under_a_file_is_one_line(tmp_path: Path, good: Path) -> None:
    result = _invoke("export", good, "--csv", good / "x.csv")
    assert result.exit_code == 2
    line = _error_line(result)
    assert str(good / "x.csv") in line and "is not a folder" in line


@pytest.mark.skipif(not Path("/sys/kernel").is_dir(), reason="needs sysfs")
def test_export_into_sysfs_is_one_line(good: Path) -> None:
    result = _invoke("export", good, "--candump", "/sys/exo-hil-test.log")
    assert result.exit_code != 0
    assert "/sys/exo-hil-test.log: cannot create the file" in _error_line(result)


@pytest.mark.skipif(not Path("/dev/full").exists(), reason="needs /dev/full")
def test_export_to_a_full_device_leaves_no_output(tmp_path: Path, good: Path) -> None:
    first = tmp_path / "first.log"
    result = _invoke("export", good, "--candump", first, "--csv", "/dev/full")
    assert result.exit_code != 0
    line = _error_line(result)
    assert "/dev/full" in line and "No space left on device" in line
    assert list(tmp_path.iterdir()) == []  # neither the first output nor a temporary
    assert Path("/dev/full").is_char_device()


def test_a_write_error_midway_leaves_no_partial_file(
    tmp_path: Path, good: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    out = tmp_path / "out.log"
    out.write_text("the previous export\n")
    written = []

    def on_message_received(self: can.CanutilsLogWriter, msg: can.Message) -> None:
        written.append(msg)
        if len(written) > 10:
            raise OSError(28, "No space left on device")

    monkeypatch.setattr(can.CanutilsLogWriter, "on_message_received", on_message_received)
    result = _invoke("export", good, "--candump", out)
    assert result.exit_code == 2
    assert f"--candump {out}: cannot write the file: No space left on device" in _error_line(result)
    assert out.read_text() == "the previous export\n"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out.log"]


def test_export_writes_whole_files_with_normal_permissions(tmp_path: Path, good: Path) -> None:
    result = _invoke(
        "export", good, "--candump", tmp_path / "d" / "a.log", "--csv", tmp_path / "a.csv"
    )
    assert result.exit_code == 0, result.output
    assert (tmp_path / "d" / "a.log").read_text().count("\n") == len(
        valid_frames(read_log(good))[0]
    )
    umask = os.umask(0)
    os.umask(umask)
    assert (tmp_path / "a.csv").stat().st_mode & 0o777 == 0o666 & ~umask
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.csv", "d"]


def test_report_with_an_unusable_out_folder_is_one_line(tmp_path: Path, good: Path) -> None:
    outs = [good / "figures"]
    if Path("/dev/full").exists():
        outs.append(Path("/dev/full/x"))
    for out in outs:
        result = _invoke("report", good, "--out", out)
        assert result.exit_code == 2, result.output
        line = _error_line(result)
        assert f"--out {out}: cannot create the folder" in line


# ------------------------------------------------------------- 3. what is exported
def test_export_of_an_mcap_without_can_frames_is_an_error(tmp_path: Path) -> None:
    other = tmp_path / "other.mcap"  # another tool's MCAP: no /can channel
    with other.open("wb") as f:
        writer = Writer(f)
        writer.start()
        schema = writer.register_schema("pose", "jsonschema", b"{}")
        channel = writer.register_channel("/pose", "json", schema)
        writer.add_message(channel, 1, b'{"x": 1.0}', 1)
        writer.finish()  # type: ignore[no-untyped-call]
    nonframes = tmp_path / "nonframes.mcap"  # a /can channel without a usable frame
    rec = SessionRecorder(nonframes, ["a"], clock_ns=lambda: 1)
    rec._log_can(b"\xff\xff", 1)  # not a protobuf message
    rec._log_can(_can_batch(((0x800, False, False, b"\x01"),)), 2)  # a 12-bit id
    rec.close()
    for log, found in ((other, "no CAN frames"), (nonframes, "none of its 1 /can frames")):
        out = tmp_path / "out.log"
        result = _invoke("export", log, "--candump", out)
        assert result.exit_code == 2  # not a session log with frames: bad input
        line = _error_line(result)
        assert found in line and "expected an exo-hil session log with a /can channel" in line
        assert not out.exists()


# (the schema's id is a uint32: a negative id or one of 41 bits cannot be written)
BAD_RECORDS = [
    (0x800, False, False, b"\x01"),  # 12 bits, not extended
    (1 << 29, False, True, b"\x01"),  # 30 bits, extended
    (0xFFFF_FFFF, False, True, b"\x01"),  # 32 bits, extended
    (0x181, True, False, b"\0" * 102),  # a 102-byte FD payload
    (0x181, False, False, b"\0" * 9),  # a 9-byte classic payload
    (0x181, False, False, b"\0" * 12),  # a 12-byte classic payload
    (0x181, True, False, b"\0" * 12),  # a 12-byte FD payload: valid
]


def test_records_that_are_not_can_frames_are_skipped_and_counted(tmp_path: Path) -> None:
    log = _session_log(tmp_path / "crafted.mcap", cycles=5, extra_can=tuple(BAD_RECORDS))
    session = read_log(log)
    problems = [
        frame_problem((0, ident, ext, fd, False, False, True, data))
        for ident, fd, ext, data in BAD_RECORDS
    ]
    assert [p is None for p in problems] == [False] * 6 + [True]
    frames, skipped = valid_frames(session)
    assert skipped == 6
    out = tmp_path / "out.log"
    result = _invoke("export", log, "--candump", out)
    assert result.exit_code == 0, result.output
    assert "6 /can record(s) that are not valid CAN frames skipped" in result.stderr
    lines = out.read_text().splitlines()
    assert len(lines) == len(frames) == len(can_fields(session)) - 6
    for line in lines:  # "(time) vcan0 ID#DATA R" or, CAN FD, "ID##<flags>DATA R"
        ident, data = line.split()[2].split("#", 1)
        assert not ident.startswith("-") and len(ident) in (3, 8)
        payload = bytes.fromhex(data[2:] if data.startswith("#") else data)
        assert len(payload) <= (64 if data.startswith("#") else 8)
    # the limits audit counts the same records as not CAN frames, batch or not
    for batch in (True, False):
        audit = frame_audit(session, CODEC, NODES, batch=batch)
        assert audit.invalid == 6
        assert audit.frames == len(can_fields(session))
        assert audit.commands == 5
    a, b = (frame_audit(session, CODEC, NODES, batch=x) for x in (True, False))
    assert (a.undecodable, a.statuses) == (b.undecodable, b.statuses)
    for x, y in zip(a.commanded, b.commanded, strict=True):
        assert np.array_equal(x, y)


def test_export_writes_what_python_can_writes_of_the_valid_frames(tmp_path: Path) -> None:
    """The export reads the frames into columns and writes them a block at a time: the
    files are byte for byte python-can's writers fed the log's valid frames whole, on a
    log with records that are not CAN frames."""
    log = _session_log(tmp_path / "crafted.mcap", cycles=30, extra_can=tuple(BAD_RECORDS))
    frames, skipped = valid_frames(read_log(log))
    assert skipped == 6 and frames
    for option in ("--candump", "--csv"):
        expected = tmp_path / f"expected{option}"
        writer: can.Listener = (
            can.CanutilsLogWriter(expected, channel="can7")
            if option == "--candump"
            else can.CSVWriter(expected)
        )
        for _, msg in frames:
            msg.channel = "can7"
            writer.on_message_received(msg)
        writer.stop()
        out = tmp_path / f"out{option}"
        result = _invoke("export", log, option, out, "--channel", "can7")
        assert result.exit_code == 0, result.output
        assert out.read_bytes() == expected.read_bytes(), option
        assert f"{len(frames)} frames -> {out}" in result.stdout


@settings(max_examples=300, deadline=None)
@given(
    ident=st.integers(-1, 1 << 32),
    ext=st.booleans(),
    fd=st.booleans(),
    length=st.integers(0, 70),
)
def test_the_columns_validity_is_frame_problem(
    ident: int, ext: bool, fd: bool, length: int
) -> None:
    cols = CanColumns(
        t_ns=np.zeros(1, dtype=np.int64),
        ident=np.array([ident], dtype=np.int64),
        extended=np.array([ext]),
        fd=np.array([fd]),
        brs=np.zeros(1, dtype=bool),
        error=np.zeros(1, dtype=bool),
        rx=np.ones(1, dtype=bool),
        foreign=np.zeros(1, dtype=bool),
        length=np.array([length], dtype=np.int64),
        payload=np.zeros((1, length), dtype=np.uint8),
    )
    fields = (0, ident, ext, fd, False, False, True, bytes(length))
    assert bool(valid_mask(cols)[0]) == (frame_problem(fields) is None)


# ------------------------------------------------------------ 4-6. report verdicts
def test_report_of_a_log_without_commands_is_no_data(tmp_path: Path) -> None:
    log = _session_log(tmp_path / "dead.mcap", commands=False, controller=None)
    result = _invoke("report", log, "--no-plots")
    assert result.exit_code == 3, result.output
    assert "limit violations: 0 -> NO DATA" in result.stdout
    assert "PASS" not in result.stdout
    assert ":dead" not in result.stdout
    assert result.stdout.splitlines()[1].split() == ["joint", "dead"]
    assert "NO DATA" in _error_line(result)


def _strict(text: str) -> object:
    def refuse(name: str) -> object:
        raise ValueError(f"not strict JSON: {name}")

    return json.loads(text, parse_constant=refuse)


def test_report_json_is_strict_and_labels_as_the_table(tmp_path: Path, good: Path) -> None:
    dead = _session_log(tmp_path / "dead.mcap", commands=False, controller=None)
    result = _invoke("report", dead, "--no-plots", "--json")
    assert result.exit_code == 3
    data = _strict(result.stdout)
    assert isinstance(data, dict)
    (entry,) = data["logs"]
    assert entry["rms_velocity_error"] == [None] * len(CFG.robot.joints)
    assert (entry["verdict"], entry["label"], entry["name"]) == ("NO DATA", "dead", CFG.name)
    result = _invoke("report", good, "--no-plots", "--json")
    assert result.exit_code == 0, result.output
    (entry,) = _strict(result.stdout)["logs"]  # type: ignore[index]
    table = _invoke("report", good, "--no-plots").stdout
    assert entry["label"] == "mfacc:good" == table.splitlines()[1].split()[1]
    assert entry["verdict"] == "PASS" and entry["name"] == CFG.name


def test_a_limit_exceeded_in_the_frames_fails_the_report(tmp_path: Path, good: Path) -> None:
    steep = _session_log(tmp_path / "steep.mcap", step_nm=0.05)  # Δu 0.05 > 0.02 N·m
    result = _invoke("report", good, steep, "--no-plots")
    assert result.exit_code == 1, result.output
    assert "-> FAIL" in result.stdout and "-> PASS" in result.stdout
    line = _error_line(result)
    assert "FAILED" in line and "steep.mcap" in line and "good.mcap" not in line


def test_an_applied_step_over_a_gap_of_periods_is_no_violation(tmp_path: Path) -> None:
    # the master stalled 10 periods after cycle 29 while the drives ramped 0.1 N·m (5
    # steps of 0.02): within the rate limit for the time that passed
    ramp = _session_log(
        tmp_path / "gap.mcap",
        applied=lambda k: 0.1 if k >= 30 else 0.0,
        period_of=lambda k: k + 1 + (10 if k >= 30 else 0),
    )
    result = _invoke("report", ramp, "--no-plots")
    assert result.exit_code == 0, result.output
    assert "-> PASS" in result.stdout
    # the same step from one period to the next is 5 times the rate limit
    jump = _session_log(tmp_path / "jump.mcap", applied=lambda k: 0.1 if k >= 30 else 0.0)
    result = _invoke("report", jump, "--no-plots")
    assert result.exit_code == 1 and "-> FAIL" in result.stdout


def test_report_help_documents_the_exit_codes() -> None:
    text = " ".join(_invoke("report", "--help").stdout.split())
    assert "3 the audit of some log has no verdict" in text
    assert "1 some log FAILs it" in text


# ------------------------------------------------------ 7. corrupt, not truncated
def _records(data: bytes) -> list[tuple[int, int, int]]:
    pos, out = 8, []
    while pos < len(data) - 8:
        opcode, length = struct.unpack_from("<BQ", data, pos)
        out.append((opcode, pos, length))
        pos += 9 + length
    return out


def test_a_corrupt_chunk_is_skipped_and_the_rest_read(tmp_path: Path, good: Path) -> None:
    data = good.read_bytes()
    chunks = [r for r in _records(data) if r[0] == 0x06]
    assert len(chunks) >= 5
    _, start, length = chunks[len(chunks) // 2]
    bad = bytearray(data)
    bad[start + 9 + length // 2] ^= 0xFF  # a byte inside the chunk's compressed data
    path = tmp_path / "bad.mcap"
    path.write_bytes(bytes(bad))
    full, log = read_log(good), read_log(path)
    assert not log.truncated
    assert log.corrupt and log.corrupt_chunks == 1
    lost = sum(len(full.raw(t)) for t in full.topics) - sum(len(log.raw(t)) for t in log.topics)
    assert log.skipped_messages == lost > 0
    assert "1 chunk(s) skipped" in log.corruption
    # messages after the bad chunk are read: the last /controller record is there
    assert log.raw("/controller")[-1] == full.raw("/controller")[-1]
    result = _invoke("report", path, "--no-plots")
    assert result.exit_code == 3, result.output
    assert "is corrupt" in result.stdout and "truncated" not in result.stdout
    assert "-> INCOMPLETE" in result.stdout and "PASS" not in result.stdout
    assert "INCOMPLETE" in _error_line(result)


def test_a_chunk_hidden_by_a_corrupt_opcode_is_found_missing(tmp_path: Path, good: Path) -> None:
    data = bytearray(good.read_bytes())
    _, start, _ = [r for r in _records(bytes(data)) if r[0] == 0x06][2]
    data[start] = 0x7E  # an opcode no reader knows: the chunk would be skipped silently
    path = tmp_path / "op.mcap"
    path.write_bytes(bytes(data))
    log = read_log(path)
    assert log.corrupt and not log.truncated
    assert log.skipped_messages and log.skipped_messages > 0


@pytest.mark.parametrize("short", [1, 8, 10, 29, 40])
def test_a_log_cut_inside_its_summary_or_footer_is_truncated(
    tmp_path: Path, good: Path, short: int
) -> None:
    path = tmp_path / "cut.mcap"
    path.write_bytes(good.read_bytes()[:-short])
    log = read_log(path)
    assert log.truncated and not log.corrupt
    assert log.truncation_reason
    assert len(log.raw("/can")) == len(read_log(good).raw("/can"))


@pytest.mark.parametrize("size", [5, 8, 100, 1000])
def test_a_log_cut_before_its_channels_says_truncated(
    tmp_path: Path, good: Path, size: int
) -> None:
    path = tmp_path / "cut.mcap"
    path.write_bytes(good.read_bytes()[:size])
    result = _invoke("report", path, "--no-plots")
    assert result.exit_code == 2  # not a readable log: bad input
    line = _error_line(result)
    assert "truncated session log" in line and "not an exo-hil MCAP" not in line


def test_a_complete_log_is_neither_truncated_nor_corrupt(good: Path) -> None:
    log = read_log(good)
    assert not log.truncated and not log.corrupt and log.corruption == ""
