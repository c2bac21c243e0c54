"""The columnar ``/timing`` reader gives exactly what the per-message reference gives
(times, cycles, phases, every number bit for bit, the damaged messages counted alike),
over phases that change, messages another writer laid out (protobuf's own, which
leaves zeros out), a field written twice and damaged messages."""

from __future__ import annotations

import struct
from collections.abc import Callable
from pathlib import Path
from types import ModuleType

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from exo_hil.log import timing as timing_channel
from exo_hil.log import wire
from exo_hil.log.file import SessionLog
from exo_hil.log.schema import message_class

DAMAGED = b"\x0a\x7f\x01"
doubles = st.one_of(st.floats(allow_nan=True, allow_infinity=True, width=64), st.just(0.0))
counts = st.one_of(st.just(0), st.integers(0, 2**63 - 1))
FIELDS = ("cycle_time_s", "jitter_s", "read_s", "control_s", "slot_s", "log_s", "cpu_s")


def _log(messages: list[bytes]) -> SessionLog:
    log = SessionLog(path=Path("x.mcap"))
    log._raw[timing_channel.TOPIC] = [(1000 * i, m) for i, m in enumerate(messages)]
    return log


def _agree(messages: list[bytes]) -> None:
    fast_log, ref_log = _log(messages), _log(messages)
    fast = timing_channel.read(fast_log)
    ref = timing_channel.read_reference(ref_log)
    for name, a in vars(ref).items():
        b = getattr(fast, name)
        if name == "phase":
            assert a == b
        else:
            assert a.dtype == b.dtype and a.shape == b.shape and a.tobytes() == b.tobytes(), name
    assert fast_log.undecodable == ref_log.undecodable


@settings(max_examples=200, deadline=None)
@given(data=st.data())
def test_the_columnar_reader_agrees_with_the_reference(data: st.DataObject) -> None:
    enc = timing_channel.TimingEncoder()
    cls = message_class(timing_channel.SCHEMA_NAME, timing_channel.schema_data())
    messages: list[bytes] = []
    for cycle in range(data.draw(st.integers(0, 30))):
        kind = data.draw(st.sampled_from(["ours"] * 5 + ["runtime", "twice", "damaged"]))
        phase = data.draw(st.sampled_from(["move", "run", "run", "ramp", ""]))
        values = {name: data.draw(doubles) for name in FIELDS}
        overruns = data.draw(counts)
        if kind == "damaged":
            messages.append(DAMAGED)
        elif kind == "runtime":  # protobuf's layout: zeros and the empty phase left out
            m = cls(cycle=cycle, phase=phase, overruns=overruns, **values)  # type: ignore[operator]
            messages.append(bytes(m.SerializeToString()))
        else:
            parts = (values["read_s"], values["control_s"], values["slot_s"], values["log_s"])
            msg = enc.encode(
                cycle,
                phase,
                values["cycle_time_s"],
                values["jitter_s"],
                overruns,
                parts,
                values["cpu_s"],
            )
            if kind == "twice":  # the cycle time again: protobuf keeps the last
                msg += wire.tag(3, wire.I64) + struct.pack("<d", data.draw(doubles))
            messages.append(msg)
    _agree(messages)


def test_a_steady_log_is_read_in_columns(
    count_parses: Callable[[ModuleType], list[int]],
) -> None:
    """A session's messages take one skeleton per phase: no message parsed alone."""
    enc = timing_channel.TimingEncoder()
    messages = [
        enc.encode(i, "run" if i > 3 else "move", 1e-4 * i, 0.0, i // 7, (1e-5, 2e-5, 0.0, 3e-6))
        for i in range(50)
    ]
    _agree(messages)
    parsed = count_parses(timing_channel)
    series = timing_channel.read(_log(messages))
    assert len(parsed) == 2  # one message per layout (the two phases)
    assert series.cycle.tolist() == list(range(50))
    assert series.phase == ["move"] * 4 + ["run"] * 46
    assert np.array_equal(series.overruns, np.arange(50) // 7)


def test_counts_past_int64_wrap_in_both_readers() -> None:
    """fixed64 cycles and overruns past 2**63 - 1 (another writer's) wrap into the
    int64 columns alike; they are not an OverflowError of the reference."""
    big = wire.tag(1, wire.I64) + struct.pack("<Q", 2**63) + wire.tag(5, wire.I64)
    big += struct.pack("<Q", 2**64 - 1)
    _agree([big, big])
    series = timing_channel.read(_log([big]))
    assert series.cycle.tolist() == [-(2**63)] and series.overruns.tolist() == [-1]
