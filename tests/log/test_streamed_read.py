"""A log read for its analysis (``read_for_analysis``: the largest topics decoded as
the file is read, their messages not kept) gives the analysis of a log read whole,
bit for bit: complete, cut short and corrupt; and the packed store of a topic's
messages is the list of ``(time, payload)`` pairs it replaces."""

from __future__ import annotations

import dataclasses
import itertools
import struct
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from exo_hil.errors import UnreadableLogError
from exo_hil.log import can as can_channel
from exo_hil.log import controller as controller_channel
from exo_hil.log import joints as joints_channel
from exo_hil.log.file import SessionLog, read_log
from exo_hil.log.messages import Messages
from exo_hil.report.analysis import (
    ANALYSIS_READERS,
    REPORT_READERS,
    Analysis,
    analyze,
    log_codec,
    log_config,
    read_for_analysis,
    read_for_report,
)
from exo_hil.report.frames import BatchDecode, audit_key, frame_audit
from exo_hil.runtime.session import SessionResult

pairs = st.lists(st.tuples(st.integers(0, 2**64 - 1), st.binary(max_size=12)), max_size=40)


@settings(max_examples=200, deadline=None)
@given(messages=pairs, cut=st.integers(0, 45))
def test_packed_messages_are_the_pairs(messages: list[tuple[int, bytes]], cut: int) -> None:
    store = Messages(messages)
    assert len(store) == len(messages) and list(store) == messages
    assert list(reversed(store)) == messages[::-1]
    assert store[1:-1:2] == messages[1:-1:2] and store == messages
    for i in (0, -1, len(messages) // 2):
        if messages:
            assert store[i] == messages[i]
    with pytest.raises(IndexError):
        store[len(messages)]
    packed = store.packed()
    assert packed.t_ns.tolist() == [t for t, _ in messages]
    for i, (_, data) in enumerate(messages):
        assert packed.payload(i) == data
    for length, (rows, matrix) in packed.by_length.items():
        assert [messages[r][1] for r in rows.tolist()] == [bytes(row) for row in matrix]
        assert all(len(messages[r][1]) == length for r in rows.tolist())
    by_chunk = Messages()  # as read_log adds a chunk's messages: all at once
    for lo in range(0, len(messages), 7):
        part = messages[lo : lo + 7]
        by_chunk.extend([t for t, _ in part], [memoryview(d) for _, d in part])
    assert list(by_chunk) == messages
    assert by_chunk.packed().slot.tolist() == packed.slot.tolist()
    kept = Messages(messages)
    kept.truncate(cut)  # a chunk that did not parse to its end
    assert list(kept) == messages[:cut] and kept.nbytes == sum(len(d) for _, d in messages[:cut])
    kept.append(7, b"after")
    assert list(kept) == [*messages[:cut], (7, b"after")]
    kept.clear()
    assert list(kept) == [] and kept.nbytes == 0


def _facts(a: Analysis) -> dict[str, Any]:
    """What an analysis found, floats as their bits."""

    def bits(x: Any) -> Any:
        if isinstance(x, float):
            return x.hex()
        if isinstance(x, list | tuple):
            return [bits(v) for v in x]
        if isinstance(x, np.ndarray):
            return (x.dtype.str, x.shape, x.tobytes())
        if isinstance(x, dict):
            return {k: bits(v) for k, v in x.items()}
        return x

    facts = {k: bits(v) for k, v in vars(a).items() if k not in ("series", "timing_series")}
    facts["audit"] = [bits(vars(j)) for j in a.audit]
    if a.series is not None:
        facts["series"] = bits(vars(a.series))
    if a.timing_series is not None:
        facts["timing_series"] = bits(vars(a.timing_series))
    facts["timing"] = bits(vars(a.timing)) if a.timing is not None else None
    return facts


def _chunks(data: bytes) -> list[tuple[int, int]]:
    """(offset, length) of each chunk record."""
    out, pos = [], 8
    while pos + 9 <= len(data) - 8:
        opcode, length = struct.unpack_from("<BQ", data, pos)
        if opcode == 0x06:
            out.append((pos, length))
        pos += 9 + length
    return out


@pytest.fixture(scope="module")
def logs(
    default_log: tuple[Path, SessionResult], tmp_path_factory: pytest.TempPathFactory
) -> dict[str, Path]:
    """The default session's log, and copies of it cut short and with a damaged chunk."""
    path = default_log[0]
    data = path.read_bytes()
    out = tmp_path_factory.mktemp("streamed")
    cut = out / "cut.mcap"
    cut.write_bytes(data[: len(data) * 2 // 3])
    chunks = _chunks(data)
    assert len(chunks) >= 5, "the test wants a log of several chunks"
    bad = bytearray(data)
    start, length = chunks[len(chunks) // 2]
    bad[start + 9 + length // 2] ^= 0xFF  # inside the chunk's compressed records
    corrupt = out / "corrupt.mcap"
    corrupt.write_bytes(bytes(bad))
    return {"complete": path, "cut": cut, "corrupt": corrupt}


@pytest.mark.parametrize("which", ["complete", "cut", "corrupt"])
@pytest.mark.parametrize("batch_bytes", [1, 1 << 14, 32 << 20])
def test_a_streamed_log_gives_the_analysis_of_a_kept_one(
    logs: dict[str, Path], which: str, batch_bytes: int
) -> None:
    path = logs[which]
    kept = read_log(path)
    streamed = read_log(path, readers=ANALYSIS_READERS, batch_bytes=batch_bytes)
    assert (kept.truncated, kept.corrupt) == (streamed.truncated, streamed.corrupt)
    assert kept.truncated == (which == "cut") and kept.corrupt == (which == "corrupt")
    assert kept.skipped_messages == streamed.skipped_messages
    assert kept.corruption == streamed.corruption
    assert kept.topics == streamed.topics
    for topic in kept.topics:
        assert streamed.count(topic) == len(kept.raw(topic)), topic
        assert streamed.first(topic) == kept.first(topic) == kept.raw(topic)[0], topic
    assert _facts(analyze(streamed)) == _facts(analyze(kept))
    assert streamed.undecodable == kept.undecodable


@pytest.mark.parametrize("which", ["complete", "cut", "corrupt"])
def test_an_analysis_that_lets_go_of_the_frames_is_the_same(
    logs: dict[str, Path], which: str
) -> None:
    """``analyze(keep_frames=False)`` (the report's) frees the ``/can`` columns once the
    frame audit has them, and finds what the analysis of a kept log finds."""
    kept = read_log(logs[which])
    want = _facts(analyze(kept))
    streamed = read_for_analysis(logs[which])
    assert _facts(analyze(streamed, keep_frames=False)) == want
    assert "can_columns" not in streamed.cache
    with pytest.raises(ValueError, match="/can: its messages were decoded as the log"):
        can_channel.columns(streamed)  # a streamed log cannot give them again
    # nor does the audit ask for them again: it is kept, for the reproduction's metrics
    again = frame_audit(streamed, log_codec(streamed, log_config(streamed)), [1, 2, 3, 4, 5])
    assert again.commands == streamed.cache[f"frame_audit {[1, 2, 3, 4, 5]} batch"].commands
    # a log that keeps its messages decodes the columns anew
    other = read_log(logs[which])
    assert _facts(analyze(other, keep_frames=False)) == want
    assert can_channel.columns(other).count == can_channel.columns(kept).count


@pytest.mark.parametrize("which", ["complete", "cut", "corrupt"])
@pytest.mark.parametrize("batch_bytes", [1, 1 << 14, 32 << 20])
def test_a_log_audited_as_it_is_read_gives_the_analysis_of_a_kept_one(
    logs: dict[str, Path], which: str, batch_bytes: int
) -> None:
    """The report's read (``read_for_report``): the ``/can`` frames go through the
    audit's decoding batch by batch and their columns are not kept; the analysis is the
    kept log's, bit for bit, however the frames were batched."""
    want = _facts(analyze(read_log(logs[which])))
    log = read_log(logs[which], readers=REPORT_READERS, batch_bytes=batch_bytes)
    assert "can_columns" not in log.cache and audit_key([1, 2, 3, 4, 5]) in log.cache
    assert _facts(analyze(log, keep_frames=False)) == want
    with pytest.raises(ValueError, match="/can: its messages were decoded as the log"):
        can_channel.columns(log)


@settings(max_examples=25, deadline=None)
@given(
    cuts=st.lists(st.integers(0, 1 << 30), max_size=6),
    broken=st.lists(st.tuples(st.integers(0, 1 << 30), st.sampled_from(["id", "length"]))),
)
def test_property_the_batch_audit_of_blocks_is_the_audit_of_the_whole(
    logs: dict[str, Path], cuts: list[int], broken: list[tuple[int, str]]
) -> None:
    """:class:`BatchDecode` over the log's frames cut into blocks anywhere, some of them
    not CAN frames at all (an id past 11 bits, a 13-byte payload), is its audit of
    them whole: the row numbers, counts and invalid frames carry across blocks."""
    kept = read_log(logs["complete"])
    whole = can_channel.columns(kept)
    fields = [f.name for f in dataclasses.fields(whole)]
    cols = {name: getattr(whole, name).copy() for name in fields}
    for at, how in broken:
        row = at % whole.count
        if how == "id":
            cols["ident"][row] = 1 << 11
        else:
            cols["length"][row] = 13
    frames = can_channel.CanColumns(**cols)
    codec = log_codec(kept, log_config(kept))
    nodes = [1, 2, 3, 4, 5]
    one = BatchDecode(codec, nodes)
    assert one.add(frames)
    blocks = BatchDecode(codec, nodes)
    edges = sorted({0, frames.count, *(c % frames.count for c in cuts)})
    for lo, hi in itertools.pairwise(edges):
        assert blocks.add(can_channel.CanColumns(**{n: cols[n][lo:hi] for n in fields}))
    want, got = one.result(), blocks.result()
    assert got.invalid == want.invalid >= len({at % whole.count for at, _ in broken})
    assert repr(_bits_of(got)) == repr(_bits_of(want))


def _bits_of(audit: Any) -> Any:
    return {
        k: [v.tobytes() for v in x] if isinstance(x, list) else x for k, x in vars(audit).items()
    }


def _outcome(analyse: Any) -> tuple[str, Any]:
    try:
        return "analysis", _facts(analyse())
    except Exception as err:  # the error itself is the outcome to compare
        return "error", f"{type(err).__name__}: {err}"


@settings(max_examples=30, deadline=None)
@given(
    cut=st.one_of(st.none(), st.floats(0.0, 1.0)),
    flips=st.lists(st.tuples(st.floats(0.0, 1.0), st.integers(0, 7)), max_size=12),
)
def test_property_a_damaged_log_gets_the_same_report_audited_as_read(
    logs: dict[str, Path],
    tmp_path_factory: pytest.TempPathFactory,
    cut: float | None,
    flips: list[tuple[float, int]],
) -> None:
    """Any log, cut anywhere and with bits flipped anywhere (its config, DBC, chunks,
    summary): the report's read finds what a kept read finds, or fails with the same
    one-line error."""
    data = bytearray(logs["complete"].read_bytes())
    for at, bit in flips:  # (at**3: most flips near the head, where config and DBC are)
        data[int(at**3 * (len(data) - 1))] ^= 1 << bit
    if cut is not None:
        data = data[: int(cut * len(data))]
    path = tmp_path_factory.mktemp("damaged") / "log.mcap"
    path.write_bytes(bytes(data))
    kept = _outcome(lambda: analyze(read_log(path)))
    assert _outcome(lambda: analyze(read_for_report(path), keep_frames=False)) == kept


def test_a_log_without_its_config_keeps_the_frames_for_the_analysis(
    logs: dict[str, Path], tmp_path: Path
) -> None:
    """The audit reader decides at its first frames: with no config recorded before
    them it keeps the columns, and the analysis says what is missing, as before."""
    kept = read_log(logs["complete"])
    bare = SessionLog(path=tmp_path / "bare.mcap")
    reader = REPORT_READERS[can_channel.TOPIC](bare)
    reader.feed(kept.packed(can_channel.TOPIC))
    reader.finish()
    assert can_channel.columns(bare).count == can_channel.columns(kept).count > 0
    with pytest.raises(UnreadableLogError, match="carries no configuration"):
        analyze(bare)


def test_the_report_reads_its_largest_topics_as_it_goes(logs: dict[str, Path]) -> None:
    log = read_for_analysis(logs["complete"])
    for topic in (
        can_channel.TOPIC,
        controller_channel.TOPIC,
        joints_channel.STATES,
        joints_channel.TARGETS,
    ):
        assert log.streamed(topic) and log.count(topic) > 0
        with pytest.raises(ValueError, match=f"{topic}: its messages were decoded as the log"):
            log.raw(topic)
    # the other topics are kept; the frames' tuples come from the columns
    assert not log.streamed("/timing") and len(log.raw("/timing")) == log.count("/timing")
    kept = read_log(logs["complete"])
    assert can_channel.read(log) == can_channel.read(kept)


def test_a_streamed_topic_of_a_log_without_it_is_empty(tmp_path: Path) -> None:
    log = SessionLog(path=tmp_path / "x.mcap")
    assert log.first("/can") is None and log.count("/can") == 0
    assert can_channel.columns(log).count == 0
    assert controller_channel.read(log).t_ns.shape == (0,)


def test_a_failing_reader_is_not_taken_for_a_corrupt_file(logs: dict[str, Path]) -> None:
    """A reader's own error propagates as it is: the file is not called corrupt or
    truncated for it, and no chunk is counted skipped."""

    class Broken:  # fails once: a retry must not hide it
        def __init__(self, log: SessionLog) -> None:
            self.failed = False

        def feed(self, messages: Any) -> None:
            if not self.failed:
                self.failed = True
                raise RuntimeError("the reader broke")

        def finish(self) -> None:
            pass

    for batch_bytes in (1, 32 << 20):  # while the file is read, and at its end
        with pytest.raises(RuntimeError, match="the reader broke"):
            read_log(logs["complete"], readers={"/timing": Broken}, batch_bytes=batch_bytes)


def test_a_skipped_topic_is_counted_and_not_kept(logs: dict[str, Path]) -> None:
    """What ``exo-hil export`` reads: the frames in columns, the other large topics
    counted only (the statistics' count of messages still holds: not corrupt)."""
    from exo_hil.cli.export import READERS

    kept = read_log(logs["complete"])
    log = read_log(logs["complete"], readers=READERS)
    assert not log.corrupt and log.topics == kept.topics
    for topic in READERS:
        assert log.count(topic) == len(kept.raw(topic)) > 0, topic
        with pytest.raises(ValueError, match="not kept"):
            log.raw(topic)
    assert can_channel.read(log) == can_channel.read(kept)


def test_the_analysis_keeps_the_controller_entries_its_series_reads(
    logs: dict[str, Path],
) -> None:
    """The ψ̂ entries only: asking the log for another entry says so, it does not give
    a series without it."""
    from exo_hil.report.series import psi_entry

    log = read_for_analysis(logs["complete"])
    kept = controller_channel.read(read_log(logs["complete"]))
    series = controller_channel.read(log, psi_entry)
    assert sorted(series.values) == sorted(k for k in kept.values if k.startswith("psi"))
    assert series.values and all(
        series.values[k].tobytes() == kept.values[k].tobytes() for k in series.values
    )
    assert controller_channel.read(log, {"psi1"}).values.keys() == {"psi1"}
    for keys in (None, {"psi1", "theta"}, lambda k: True):
        with pytest.raises(ValueError, match="keeping some of its entries only"):
            controller_channel.read(log, keys)
