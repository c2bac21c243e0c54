"""A channel's shared-memory ring: how ``exovcan`` frames go from client to client.

Every channel has one file ``ch-<hash>.ring`` in the rendezvous directory, mapped by
the broker and by every client of the channel. It holds a header, the member table
and a ring of fixed-size frame entries. The ring *is* the bus:

- A sender takes the file's ``flock``, appends its frames at the write sequence,
  adds them to the channel's statistics, and releases the lock; then it writes one
  byte into the wake-up FIFO of every other member that is asleep. One hand-over
  per direction: no broker in between.
- A member about to sleep sets its slot's *waiting* byte under the lock (and looks
  at the write sequence once more under it); a sender reads the byte under the same
  lock. So a member that is awake (busy, or spinning on the write sequence) costs a
  sender no FIFO write, and a sleeping one always gets its wake-up. On this
  project's 2-core VM one wake-up across the cores costs ≈ 90 µs of latency and a
  FIFO write that wakes a process on the writer's own core costs the writer the
  woken process's whole turn (``docs/performance.md``).
- Every member reads the ring from its own position, so all of them see all frames
  in one total order (the order the senders took the lock), each sender's frames in
  the order it sent them.
- A member that falls more than :data:`CAPACITY` frames behind loses the oldest
  ones (as a CAN controller whose receive queue overflows); it logs how many.

The broker keeps the rendezvous: it creates the file, writes the member table on
join and leave (each change bumps ``generation``, which senders check under the
lock), and sets ``mode``. While a channel has fault injection or timing fidelity
configured, the mode is :data:`MODE_BROKER`: senders hand their frames to the
broker, which applies the faults and the bit timing and then appends them to the
ring itself. The read side is the same in both modes.

Layout (little-endian): the header (:data:`HEADER`, 256 bytes reserved), then
:data:`MAX_MEMBERS` member slots (:data:`SLOT`, 64 bytes each), then
:data:`CAPACITY` entries (:data:`ENTRY` and 64 payload bytes).
"""

from __future__ import annotations

import contextlib
import fcntl
import hashlib
import mmap
import os
import struct
import time
from collections.abc import Iterator
from pathlib import Path

from exo_hil.can.busload import frame_bits
from exo_hil.can.vbus.protocol import F_BRS, F_ERR, F_EXT, F_FD

MAGIC = b"EXVR"
VERSION = 2  # 2: the waiting byte of a member slot
MODE_DIRECT, MODE_BROKER = 0, 1
#: magic, version, write sequence, generation, mode, bitrate, data bitrate,
#: frames, error frames, bits, busy seconds, delivered copies, statistics epoch
HEADER = struct.Struct("<4sIQIIIIQQQdQd")
_SEQ = struct.Struct("<Q")
_SEQ_AT = 8
_GEN_MODE = struct.Struct("<IIII")  # generation, mode, bitrate, data bitrate
_GEN_AT = 16
_STATS = struct.Struct("<QQQdQd")
_STATS_AT = 32
#: ten 100 ms buckets of busy time: (tenth of a second since the epoch, seconds)
_BUCKET = struct.Struct("<qd")
_BUCKETS_AT = 96
N_BUCKETS = 10
HEADER_SIZE = 256
#: state (1 live), receives own frames, receives FD frames, waiting (asleep: wake it
#: through its FIFO), pid, FIFO name
SLOT = struct.Struct("<BBBBI56s")
SLOT_SIZE = 64
#: offset of the waiting byte in a slot
WAITING_AT = 3
MAX_MEMBERS = 64
#: the flags a frame's length on the wire depends on (the key of Ring.cost's cache)
_COST_FLAGS = F_FD | F_BRS | F_EXT
#: sender slot (NO_SENDER if none), flags, DLC, payload length, arbitration id, timestamp
ENTRY = struct.Struct("<BBBBId")
ENTRY_SIZE = ENTRY.size + 64
NO_SENDER = 0xFF
CAPACITY = 1 << 16
ENTRIES_AT = HEADER_SIZE + MAX_MEMBERS * SLOT_SIZE
FILE_SIZE = ENTRIES_AT + CAPACITY * ENTRY_SIZE


def ring_name(channel: str) -> str:
    """The file name of ``channel``'s ring (a hash: any channel string is a name)."""
    return "ch-" + hashlib.sha1(channel.encode()).hexdigest()[:16] + ".ring"


class Ring:
    """One process's mapping of a channel's ring file (see the module docstring)."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self._fd = os.open(path, os.O_RDWR | os.O_CLOEXEC)
        try:
            self.mm = mmap.mmap(self._fd, FILE_SIZE)
        except (OSError, ValueError):
            os.close(self._fd)
            raise
        self._costs: dict[tuple[int, int, int, int], tuple[int, float]] = {}

    @classmethod
    def create(cls, path: Path, bitrate: int, data_bitrate: int) -> Ring:
        """A fresh, empty ring at ``path`` (a stale file of an earlier broker is replaced)."""
        tmp = path.with_suffix(".new")
        fd = os.open(tmp, os.O_RDWR | os.O_CREAT | os.O_TRUNC | os.O_CLOEXEC, 0o600)
        try:
            os.ftruncate(fd, FILE_SIZE)
            head = HEADER.pack(
                MAGIC,
                VERSION,
                0,
                0,
                MODE_DIRECT,
                bitrate,
                data_bitrate,
                0,
                0,
                0,
                0.0,
                0,
                time.time(),
            )
            os.pwrite(fd, head, 0)
        finally:
            os.close(fd)
        os.replace(tmp, path)
        return cls(path)

    def close(self) -> None:
        with contextlib.suppress(ValueError, BufferError):
            self.mm.close()
        with contextlib.suppress(OSError):
            os.close(self._fd)

    # -- locking and header ------------------------------------------------------
    @contextlib.contextmanager
    def locked(self) -> Iterator[None]:
        fcntl.flock(self._fd, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(self._fd, fcntl.LOCK_UN)

    def lock(self) -> None:
        fcntl.flock(self._fd, fcntl.LOCK_EX)

    def unlock(self) -> None:
        fcntl.flock(self._fd, fcntl.LOCK_UN)

    def check(self) -> None:
        """Raise ValueError unless the file is a ring of this version."""
        magic, version = struct.unpack_from("<4sI", self.mm, 0)
        if magic != MAGIC or version != VERSION:
            raise ValueError(f"{self.path} is not an exovcan ring of version {VERSION}")

    def write_seq(self) -> int:
        """Frames ever appended (read without the lock: it only grows)."""
        seq: int = _SEQ.unpack_from(self.mm, _SEQ_AT)[0]
        return seq

    def generation_mode(self) -> tuple[int, int, int, int]:
        """(generation, mode, bitrate, data bitrate)."""
        gen, mode, rate, data_rate = _GEN_MODE.unpack_from(self.mm, _GEN_AT)
        return gen, mode, rate, data_rate

    def set_mode(self, mode: int, bitrate: int, data_bitrate: int) -> None:
        """Under the lock: the transport mode and bit rates (bumps the generation)."""
        gen = _GEN_MODE.unpack_from(self.mm, _GEN_AT)[0]
        _GEN_MODE.pack_into(self.mm, _GEN_AT, (gen + 1) & 0xFFFFFFFF, mode, bitrate, data_bitrate)

    # -- members --------------------------------------------------------------------
    def set_slot(self, index: int, pid: int, fifo: str, *, own: bool, can_fd: bool) -> None:
        """Under the lock: make ``index`` a live member (bumps the generation)."""
        SLOT.pack_into(
            self.mm, HEADER_SIZE + index * SLOT_SIZE, 1, own, can_fd, 0, pid, fifo.encode()
        )
        self._bump()

    def clear_slot(self, index: int) -> None:
        """Under the lock: free ``index`` (bumps the generation)."""
        SLOT.pack_into(self.mm, HEADER_SIZE + index * SLOT_SIZE, 0, 0, 0, 0, 0, b"")
        self._bump()

    def _bump(self) -> None:
        gen, mode, rate, data_rate = _GEN_MODE.unpack_from(self.mm, _GEN_AT)
        _GEN_MODE.pack_into(self.mm, _GEN_AT, (gen + 1) & 0xFFFFFFFF, mode, rate, data_rate)

    def members(self) -> list[tuple[int, bool, bool, str]]:
        """Live members: (slot, receives own frames, receives FD frames, FIFO name)."""
        out = []
        for i in range(MAX_MEMBERS):
            state, own, can_fd, _wait, _pid, name = SLOT.unpack_from(
                self.mm, HEADER_SIZE + i * SLOT_SIZE
            )
            if state:
                out.append((i, bool(own), bool(can_fd), name.rstrip(b"\0").decode()))
        return out

    def set_waiting(self, index: int, waiting: bool) -> None:
        """Member ``index`` is asleep (True: senders wake it) or awake. Set it under the
        lock; clearing it needs none (a stale True only costs a spare wake-up)."""
        self.mm[HEADER_SIZE + index * SLOT_SIZE + WAITING_AT] = 1 if waiting else 0

    def waiting(self, index: int) -> bool:
        """Under the lock: whether member ``index`` sleeps until it is woken."""
        return self.mm[HEADER_SIZE + index * SLOT_SIZE + WAITING_AT] != 0

    # -- frames ---------------------------------------------------------------------
    def cost(self, flags: int, length: int, bitrate: int, data_bitrate: int) -> tuple[int, float]:
        """(bits, seconds) of a frame, worst case (as the broker's statistics), cached."""
        key = (flags & _COST_FLAGS, length, bitrate, data_bitrate)
        hit = self._costs.get(key)
        if hit is None:
            fd = bool(flags & F_FD)
            n = min(length, 64 if fd else 8)
            nominal, data = frame_bits(
                n, fd=fd, extended=bool(flags & F_EXT), brs=bool(flags & F_BRS)
            )
            hit = (nominal + data, nominal / bitrate + data / data_bitrate)
            self._costs[key] = hit
        return hit

    def append(
        self,
        frames: list[tuple[int, int, int, float, bytes]],
        sender: int,
        delivered: int,
        account: bool,
    ) -> None:
        """Under the lock: append ``frames`` (flags, arbitration id, DLC, timestamp, data)
        from slot ``sender``; count them (with ``account``) and the copies delivered."""
        mm = self.mm
        seq: int = _SEQ.unpack_from(mm, _SEQ_AT)[0]
        pack = ENTRY.pack_into
        at = ENTRIES_AT
        _, _, rate, data_rate = _GEN_MODE.unpack_from(mm, _GEN_AT)
        costs, cost = self._costs, self.cost
        new_bits = errors = 0
        added = 0.0
        for flags, arb, dlc, ts, data in frames:
            off = at + (seq % CAPACITY) * ENTRY_SIZE
            n = len(data)
            pack(mm, off, sender, flags, dlc, n, arb, ts)
            mm[off + 16 : off + 16 + n] = data
            seq += 1
            if account:  # (cost's cache, looked up here: a call less a frame)
                hit = costs.get((flags & _COST_FLAGS, n, rate, data_rate))
                b, d = hit if hit is not None else cost(flags, n, rate, data_rate)
                new_bits += b
                added += d
                if flags & F_ERR:
                    errors += 1
        # one 8-byte copy: struct's pack_into zeroes its field before filling it in,
        # and a reader (who takes no lock) must never see that transient zero
        mm[_SEQ_AT : _SEQ_AT + 8] = _SEQ.pack(seq)
        n_frames, n_err, bits, busy, n_del, t0 = _STATS.unpack_from(mm, _STATS_AT)
        if account:
            n_frames += len(frames)
            n_err += errors
            bits += new_bits
            busy += added
            self._bucket(added)
        _STATS.pack_into(mm, _STATS_AT, n_frames, n_err, bits, busy, n_del + delivered, t0)

    def _bucket(self, seconds: float) -> None:
        tenth = int(time.time() * 10)
        off = _BUCKETS_AT + (tenth % N_BUCKETS) * _BUCKET.size
        at, total = _BUCKET.unpack_from(self.mm, off)
        _BUCKET.pack_into(self.mm, off, tenth, total + seconds if at == tenth else seconds)

    def read(self, start: int, end: int) -> list[tuple[int, int, int, int, float, bytes]]:
        """Entries ``start``..``end`` (sequence numbers): (sender, flags, arbitration id,
        DLC, timestamp, data)."""
        mm = self.mm
        unpack = ENTRY.unpack_from
        out = []
        for seq in range(start, end):
            off = ENTRIES_AT + (seq % CAPACITY) * ENTRY_SIZE
            sender, flags, dlc, n, arb, ts = unpack(mm, off)
            out.append((sender, flags, arb, dlc, ts, mm[off + 16 : off + 16 + n]))
        return out

    # -- statistics -----------------------------------------------------------------
    def stats(self) -> tuple[int, int, int, float, int, float, float]:
        """Under the lock: (frames, error frames, bits, busy s, delivered, epoch, busy s
        of the last second)."""
        frames, err, bits, busy, delivered, t0 = _STATS.unpack_from(self.mm, _STATS_AT)
        now = int(time.time() * 10)
        recent = 0.0
        for i in range(N_BUCKETS):
            at, total = _BUCKET.unpack_from(self.mm, _BUCKETS_AT + i * _BUCKET.size)
            if at > now - N_BUCKETS:
                recent += total
        return frames, err, bits, busy, delivered, t0, recent

    def reset_stats(self, t0: float) -> None:
        """Under the lock: zero the statistics from epoch ``t0``."""
        _STATS.pack_into(self.mm, _STATS_AT, 0, 0, 0, 0.0, 0, t0)
        for i in range(N_BUCKETS):
            _BUCKET.pack_into(self.mm, _BUCKETS_AT + i * _BUCKET.size, 0, 0.0)
