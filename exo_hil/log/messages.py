"""The messages of one topic, packed: no Python object per message.

A long session log has millions of messages (a 300 s 8-joint session: 1.8 million,
686 MB of payloads). Held as ``(time, bytes)`` tuples they cost ≈ 130 bytes of
objects each on top of their payload, and the columnar readers
(:mod:`exo_hil.log.skeleton`) then joined every payload of a length into one more
copy to make their byte matrix. :class:`Messages` keeps the log times in one array
and the payloads of each length one after another in one buffer per length, so a
length's byte matrix is that buffer seen as ``(messages, length)``: no copy
(:meth:`Messages.packed`).

It is a sequence of ``(log_time_ns, payload)`` pairs to everyone else: indexing and
iterating make the pair of a message when it is asked for.
"""

from __future__ import annotations

from array import array
from collections.abc import Iterable, Iterator, Sequence
from dataclasses import dataclass
from typing import overload

import numpy as np
from numpy.typing import NDArray


@dataclass(frozen=True)
class Packed:
    """A topic's messages as arrays (views of the :class:`Messages` they come from)."""

    #: per message: its log time (ns, as written: unsigned) and payload length
    t_ns: NDArray[np.uint64]
    length: NDArray[np.int64]
    #: per payload length: the indexes of its messages (in log order) and their
    #: payloads, one row each
    by_length: dict[int, tuple[NDArray[np.int64], NDArray[np.uint8]]]
    #: per message: its row in the matrix of its length
    slot: NDArray[np.int64]

    def __len__(self) -> int:
        return len(self.t_ns)

    def payload(self, i: int) -> bytes:
        """The payload of message ``i``."""
        return bytes(self.by_length[int(self.length[i])][1][self.slot[i]].tobytes())


class Messages(Sequence[tuple[int, bytes]]):
    """``(log_time_ns, payload)`` of each message of a topic, in log order, packed.

    :meth:`append` while reading; once :meth:`packed` has given out its views the
    store is read-only (a buffer with views cannot grow: :class:`BufferError`)."""

    __slots__ = ("_buckets", "_counts", "_length", "_slot", "_times")

    def __init__(self, pairs: Iterable[tuple[int, bytes]] = ()) -> None:
        self._times = array("Q")
        self._length = array("q")
        self._slot = array("q")  #: the message's row in the buffer of its length
        self._buckets: dict[int, bytearray] = {}
        self._counts: dict[int, int] = {}  #: messages per payload length
        for t_ns, data in pairs:
            self.append(t_ns, data)

    def append(self, t_ns: int, data: bytes | bytearray | memoryview) -> None:
        """Add one message (``data`` is copied)."""
        n = len(data)
        count = self._counts.get(n, 0)
        if not count:
            self._buckets[n] = bytearray()
        self._counts[n] = count + 1
        self._slot.append(count)
        self._times.append(t_ns)
        self._length.append(n)
        self._buckets[n] += data

    def extend(self, t_ns: list[int], payloads: list[memoryview]) -> None:
        """Add messages, in order (a chunk's messages of this topic: its payloads of
        one length joined into their buffer at once)."""
        lengths = list(map(len, payloads))
        if not lengths:
            return
        first = lengths[0]
        if lengths.count(first) == len(lengths):  # one length: the usual chunk
            groups = {first: payloads}
        else:
            groups = {}
            for n, data in zip(lengths, payloads, strict=True):
                groups.setdefault(n, []).append(data)
        slots = []
        for n, same in groups.items():
            count = self._counts.get(n, 0)
            if not count:
                self._buckets[n] = bytearray()
            self._counts[n] = count + len(same)
            self._buckets[n] += b"".join(same)
            slots.append(range(count, count + len(same)))
        if len(groups) == 1:
            self._slot.extend(slots[0])
        else:  # each message's row in its length's buffer, in log order
            nexts = {n: iter(r) for n, r in zip(groups, slots, strict=True)}
            self._slot.extend(next(nexts[n]) for n in lengths)
        self._times.fromlist(t_ns)
        self._length.fromlist(lengths)

    def clear(self) -> None:
        """Forget every message (the views :meth:`packed` gave out keep theirs)."""
        self._times, self._length, self._slot = array("Q"), array("q"), array("q")
        self._buckets, self._counts = {}, {}

    def truncate(self, n: int) -> None:
        """Keep the first ``n`` messages only (a chunk that did not parse to the end)."""
        for length in self._length[n:]:
            self._counts[length] -= 1
            if length:
                del self._buckets[length][-length:]
        del self._times[n:], self._length[n:], self._slot[n:]

    def __len__(self) -> int:
        return len(self._times)

    @overload
    def __getitem__(self, i: int) -> tuple[int, bytes]: ...
    @overload
    def __getitem__(self, i: slice) -> list[tuple[int, bytes]]: ...
    def __getitem__(self, i: int | slice) -> tuple[int, bytes] | list[tuple[int, bytes]]:
        if isinstance(i, slice):
            return [self._pair(k) for k in range(*i.indices(len(self)))]
        if i < 0:
            i += len(self)
        if not 0 <= i < len(self):
            raise IndexError("message index out of range")
        return self._pair(i)

    def _pair(self, i: int) -> tuple[int, bytes]:
        n = self._length[i]
        start = self._slot[i] * n
        return self._times[i], bytes(self._buckets[n][start : start + n]) if n else b""

    def __iter__(self) -> Iterator[tuple[int, bytes]]:
        return (self._pair(i) for i in range(len(self)))

    def __reversed__(self) -> Iterator[tuple[int, bytes]]:
        return (self._pair(i) for i in range(len(self) - 1, -1, -1))

    def __eq__(self, other: object) -> bool:
        if isinstance(other, Messages | list | tuple):
            return len(self) == len(other) and all(a == b for a, b in zip(self, other, strict=True))
        return NotImplemented

    __hash__ = None  # type: ignore[assignment]

    def __repr__(self) -> str:
        return f"<Messages: {len(self)} messages, {self.nbytes} bytes>"

    @property
    def nbytes(self) -> int:
        """The payloads' bytes."""
        return sum(len(b) for b in self._buckets.values())

    def packed(self) -> Packed:
        """The messages as arrays: views of this store's buffers, no copy."""
        length = np.frombuffer(self._length, dtype=np.int64) if self else _EMPTY_I
        by_length = {}
        for n in sorted(k for k, count in self._counts.items() if count):
            rows = np.flatnonzero(length == n)
            if n:  # the rows of a length's buffer are its messages in log order
                matrix = np.frombuffer(self._buckets[n], dtype=np.uint8).reshape(-1, n)
            else:
                matrix = np.zeros((len(rows), 0), dtype=np.uint8)
            by_length[n] = (rows, matrix)
        t_ns = np.frombuffer(self._times, dtype=np.uint64) if self else _EMPTY_U
        slot = np.frombuffer(self._slot, dtype=np.int64) if self else _EMPTY_I
        return Packed(t_ns, length, by_length, slot)


_EMPTY_I = np.zeros(0, dtype=np.int64)
_EMPTY_U = np.zeros(0, dtype=np.uint64)


def as_messages(messages: Sequence[tuple[int, bytes]]) -> Messages:
    """``messages`` as :class:`Messages` (as it is, if it is one)."""
    return messages if isinstance(messages, Messages) else Messages(messages)
