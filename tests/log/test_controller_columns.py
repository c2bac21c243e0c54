"""The columnar ``/controller`` reader gives exactly what the per-message reference
gives: every time, phase, control law and numeric column, bit for bit, and the same
count of damaged messages, over logs whose layouts change, whose texts change every
cycle, and messages laid out by another writer (the protobuf runtime, unpacked
values, a field twice)."""

from __future__ import annotations

import struct
from collections.abc import Callable, Mapping
from pathlib import Path
from types import ModuleType

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from exo_hil.log import controller as controller_channel
from exo_hil.log import skeleton, wire
from exo_hil.log.file import SessionLog
from exo_hil.log.schema import message_class
from tests.log.streaming import BATCHES, streamed

DAMAGED = b"\x0a\x7f\x01"
doubles = st.floats(allow_nan=True, allow_infinity=True, width=64)
value = st.one_of(
    doubles,
    st.lists(doubles, min_size=0, max_size=3),
    st.sampled_from(["a", "piqp"]),
)


def _runtime_message(cycle: int, info: Mapping[str, object]) -> bytes:
    """The same message serialised by the protobuf runtime (another writer's layout)."""
    cls = message_class(controller_channel.SCHEMA_NAME, controller_channel.schema_data())
    m = cls(cycle=cycle, phase="run", controller="mfacc", solve_time_s=1e-5)
    for k, v in info.items():
        e = m.info.add(name=k)
        if isinstance(v, str):
            e.text = v
        else:
            e.values.extend(v if isinstance(v, list) else [v])
    return bytes(m.SerializeToString())


def _unpacked(cycle: int, name: str, x: float) -> bytes:
    """One entry whose value is written unpacked (wire type I64, as proto2 does)."""
    entry = wire.string_field(1, name) + wire.tag(2, wire.I64) + struct.pack("<d", x)
    return (
        wire.tag(1, wire.I64)
        + struct.pack("<Q", cycle)
        + wire.tag(5, wire.LEN)
        + wire.varint(len(entry))
        + entry
    )


def _same_series(log_a: SessionLog, log_b: SessionLog, keys: set[str] | None) -> None:
    fast = controller_channel.read(log_a, keys)
    ref = controller_channel.read_reference(log_b, keys)
    assert np.array_equal(fast.t_ns, ref.t_ns)
    assert fast.phase == ref.phase and fast.controller == ref.controller
    assert fast.values.keys() == ref.values.keys()
    for k, col in ref.values.items():
        assert fast.values[k].shape == col.shape and fast.values[k].tobytes() == col.tobytes()
    assert log_a.undecodable == log_b.undecodable
    messages = [data for _, data in log_b.raw(controller_channel.TOPIC)]
    for batch in BATCHES:  # as read_log streams it: the same, batch by batch
        log_c = streamed(messages, controller_channel.reader(), batch)
        got = controller_channel.read(log_c, keys)
        assert np.array_equal(got.t_ns, ref.t_ns // 1000)  # the times here: 0, 1, ...
        assert got.phase == ref.phase and got.controller == ref.controller
        assert got.values.keys() == ref.values.keys(), batch
        for k, col in ref.values.items():
            assert got.values[k].tobytes() == col.tobytes() and got.values[k].shape == col.shape
        assert log_c.undecodable == log_b.undecodable


def _log(messages: list[bytes]) -> SessionLog:
    log = SessionLog(path=Path("x.mcap"))
    log._raw[controller_channel.TOPIC] = [(1000 * i, m) for i, m in enumerate(messages)]
    return log


@settings(max_examples=150, deadline=None)
@given(
    keys=st.lists(st.sampled_from(["psi", "phi", "u", "qp", "e"]), min_size=1, unique=True),
    data=st.data(),
    filter_keys=st.one_of(st.none(), st.sets(st.sampled_from(["psi", "phi", "u", "x"]))),
)
def test_the_columnar_reader_agrees_with_the_reference(
    keys: list[str], data: st.DataObject, filter_keys: set[str] | None
) -> None:
    enc = controller_channel.ControllerEncoder()
    messages: list[bytes] = []
    steady = {k: data.draw(value) for k in keys}
    for cycle in range(data.draw(st.integers(0, 40))):
        kind = data.draw(
            st.sampled_from(["steady"] * 6 + ["new", "drop", "damaged", "runtime", "unpacked"])
        )
        phase = data.draw(st.sampled_from(["move", "run", "run", "ramp"]))
        if kind == "new":  # a value of another kind or length from now on
            steady[data.draw(st.sampled_from(keys))] = data.draw(value)
        if kind == "damaged":
            messages.append(DAMAGED)
            continue
        info = dict(steady)
        if kind == "drop":
            info.pop(data.draw(st.sampled_from(keys)))
        # the numbers change every cycle (the bytes a skeleton leaves free)
        info = {
            k: [x + cycle for x in v]
            if isinstance(v, list)
            else (v + cycle if isinstance(v, float) else v)
            for k, v in info.items()
        }
        if kind == "runtime":
            messages.append(_runtime_message(cycle, info))
        elif kind == "unpacked":
            messages.append(_unpacked(cycle, data.draw(st.sampled_from(keys)), float(cycle)))
        else:
            solve = data.draw(doubles)
            messages.append(enc.encode(cycle, phase, "mfacc", solve, info))
    _same_series(_log(messages), _log(messages), filter_keys)


def test_texts_that_change_every_cycle_fall_back_and_still_agree() -> None:
    """More skeletons of one length than the reader tries: the rest one at a time."""
    enc = controller_channel.ControllerEncoder()
    messages = [
        enc.encode(i, "run", "mfacc", 1e-5, {"u": [float(i), 2.0], "backend": f"q{i % 10}"})
        for i in range(60)
    ]
    _same_series(_log(messages), _log(messages), None)
    series = controller_channel.read(_log(messages))
    assert series.values["u"][:, 0].tolist() == [float(i) for i in range(60)]


def test_a_message_with_a_field_twice_is_read_as_protobuf_reads_it() -> None:
    """Protobuf keeps the last of a scalar field written twice: no skeleton may guess."""
    enc = controller_channel.ControllerEncoder()
    good = enc.encode(1, "run", "mfacc", 1e-5, {"u": 1.0})
    twice = good + wire.string_field(2, "ramp")
    series = controller_channel.read(_log([good, twice, good]))
    assert series.phase == ["run", "ramp", "run"]
    _same_series(_log([good, twice, good]), _log([good, twice, good]), None)


def test_a_damaged_first_message_leaves_the_rest_columnar() -> None:
    """A damaged message of the same length as the good ones does not send them all
    down the slow path, and is counted once."""
    enc = controller_channel.ControllerEncoder()
    good = [enc.encode(i, "run", "mfacc", 1e-5, {"u": float(i)}) for i in range(5)]
    damaged = b"\x0a" + bytes([len(good[0])]) + good[0][2:]  # a length past the end
    assert len(damaged) == len(good[0])
    log = _log([damaged, *good])
    series = controller_channel.read(log)
    assert series.values["u"][:, 0].tolist() == [0.0, 1.0, 2.0, 3.0, 4.0]
    assert log.undecodable == {controller_channel.TOPIC: 1}
    _same_series(_log([damaged, *good]), _log([damaged, *good]), None)


def test_a_steady_log_is_parsed_by_protobuf_once_per_layout(
    count_parses: Callable[[ModuleType], list[int]],
) -> None:
    """The point of the reader: a session's cycles are not parsed one by one."""
    parsed = count_parses(controller_channel)
    enc = controller_channel.ControllerEncoder()
    messages = [
        enc.encode(i, phase, "mfacc", 1e-5 * i, {"u": [float(i), 1.0], "qp": "piqp"})
        for phase in ("move", "run", "ramp")
        for i in range(200)
    ]
    series = controller_channel.read(_log(messages))
    assert len(series.t_ns) == 600 and series.phase[::200] == ["move", "run", "ramp"]
    assert len(parsed) == 3  # one skeleton per phase


def test_rows_compared_in_blocks_give_the_same_series(monkeypatch: pytest.MonkeyPatch) -> None:
    """A long log's rows are matched block by block: blocks of 3 rows, two layouts of
    one length interleaved across the blocks' edges."""
    monkeypatch.setattr(skeleton, "_BLOCK", 3)
    enc = controller_channel.ControllerEncoder()
    phases = ["move", "ramp", "ramp", "move", "move", "move", "ramp", "move", "ramp", "ramp"]
    messages = [enc.encode(i, p, "mfacc", 1e-5, {"u": float(i)}) for i, p in enumerate(phases)]
    series = controller_channel.read(_log(messages))
    assert series.phase == phases
    assert series.values["u"][:, 0].tolist() == [float(i) for i in range(10)]
    _same_series(_log(messages), _log(messages), None)
