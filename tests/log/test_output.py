"""The log's file wrapper (``exo_hil.log.output.LogFile``): it keeps the position
itself, so that foxglove-sdk's position queries cost no seek of the file, and writes
the same bytes as the file would be written directly."""

from __future__ import annotations

import io
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from exo_hil.log.output import LogFile


class _Counting(io.BytesIO):
    """A file that counts the seeks it is asked for."""

    def __init__(self) -> None:
        super().__init__()
        self.seeks = 0

    def seek(self, offset: int, whence: int = 0) -> int:
        self.seeks += 1
        return super().seek(offset, whence)


_op = st.one_of(
    st.tuples(st.just("write"), st.binary(min_size=0, max_size=40)),
    st.tuples(st.just("tell"), st.just(b"")),
    st.tuples(st.just("end"), st.just(b"")),
    st.tuples(st.just("back"), st.integers(0, 200)),
)


@settings(max_examples=150, deadline=None)
@given(ops=st.lists(_op, max_size=40))
def test_the_wrapper_writes_and_seeks_as_the_file_does(ops: list[tuple[str, object]]) -> None:
    """What the SDK's writer does (write, ask its position, seek back to fill in a
    length, seek to the end) gives the same positions and bytes through the wrapper
    as on the file itself; asking the position never seeks the file."""
    plain, inner = io.BytesIO(), _Counting()
    wrapped = LogFile(inner, Path("x.mcap"))
    moves = 0
    for kind, arg in ops:
        if kind == "write":
            assert isinstance(arg, bytes)
            assert wrapped.write(arg) == plain.write(arg)
        elif kind == "tell":
            assert wrapped.seek(0, 1) == plain.seek(0, 1)
        elif kind == "end":
            before = plain.tell()
            assert wrapped.seek(0, 2) == plain.seek(0, 2)
            moves += plain.tell() != before
        else:
            assert isinstance(arg, int)
            target = min(arg, len(plain.getvalue()))
            before = plain.tell()
            assert wrapped.seek(target) == plain.seek(target)
            moves += target != before
    assert inner.getvalue() == plain.getvalue()
    assert inner.seeks == moves  # only the seeks that move the position reach the file


def test_after_a_failed_write_the_position_goes_on_as_if_written() -> None:
    class Full(io.BytesIO):
        def write(self, data: object) -> int:
            raise OSError(28, "No space left on device")

    f = LogFile(Full(), Path("x.mcap"))
    assert f.write(b"abcd") == 4 and f.seek(0, 1) == 4
    assert f.seek(1) == 1 and f.write(b"zz") == 2 and f.seek(0, 2) == 4
    assert f.error is not None and "No space left" in str(f.failure())


@pytest.mark.parametrize(("offset", "whence", "message"), [(-1, 0, "0 or more"), (0, 3, "whence")])
def test_a_bad_seek_is_refused_in_one_line(offset: int, whence: int, message: str) -> None:
    with pytest.raises(ValueError, match=message):
        LogFile(io.BytesIO(), Path("x.mcap")).seek(offset, whence)
