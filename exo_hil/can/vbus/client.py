"""``ExoVirtualBus``: the python-can interface ``exovcan`` (cross-process virtual CAN).

Registered through the ``can.interface`` entry point, so
``can.Bus(interface="exovcan", channel="vcan0")``, ``python -m can.logger -i exovcan
-c vcan0`` and ``python -m can.viewer -i exovcan -c vcan0`` work from any process of
the same user. The first client starts the broker (:mod:`exo_hil.can.vbus.broker`),
which keeps the membership; frames go from client to client through the channel's
shared-memory ring (:mod:`exo_hil.can.vbus.ring`).
"""

from __future__ import annotations

import collections
import contextlib
import itertools
import logging
import os
import select
import socket
import stat
import time
from collections.abc import Sequence
from typing import Any

import can
from can import CanProtocol

from exo_hil.can.vbus import protocol
from exo_hil.can.vbus.protocol import F_BRS, F_ERR, F_ESI, F_EXT, F_FD, F_RTR
from exo_hil.can.vbus.ring import CAPACITY, MODE_BROKER, Ring
from exo_hil.can.vbus.spin import SpinBudget

_log = logging.getLogger(__name__)
_fifo_ids = itertools.count()


def received(
    flags: int, arb: int, dlc: int, ts: float, data: bytes, channel: str, is_rx: bool
) -> can.Message:
    """The ``can.Message`` of a frame read from the ring: what python-can's constructor
    makes of it (:func:`received_reference`), slot for slot, without its keyword call
    (0.60 against 1.46 µs a frame, ``tools/bench_can.py``; ``tests/can/test_can_vbus.py``
    holds the two equal)."""
    msg = _new_message(_Message)
    msg.timestamp = ts
    msg.arbitration_id = arb
    msg.is_extended_id = bool(flags & F_EXT)
    msg.is_remote_frame = rtr = bool(flags & F_RTR)
    msg.is_error_frame = bool(flags & F_ERR)
    msg.channel = channel
    msg.is_fd = bool(flags & F_FD)
    msg.is_rx = is_rx
    msg.bitrate_switch = bool(flags & F_BRS)
    msg.error_state_indicator = bool(flags & F_ESI)
    msg.data = bytearray() if rtr else bytearray(data)
    msg.dlc = dlc
    return msg


def received_reference(
    flags: int, arb: int, dlc: int, ts: float, data: bytes, channel: str, is_rx: bool
) -> can.Message:
    """:func:`received` through python-can's own constructor (its reference)."""
    return can.Message(
        timestamp=ts,
        arbitration_id=arb,
        is_extended_id=bool(flags & F_EXT),
        is_remote_frame=bool(flags & F_RTR),
        is_error_frame=bool(flags & F_ERR),
        is_fd=bool(flags & F_FD),
        bitrate_switch=bool(flags & F_BRS),
        error_state_indicator=bool(flags & F_ESI),
        dlc=dlc,
        data=data,
        channel=channel,
        is_rx=is_rx,
        check=False,
    )


_Message = can.Message
_new_message = can.Message.__new__


class ExoVirtualBus(can.BusABC):
    """A client of an ``exovcan`` channel.

    Frames go straight into the channel's shared-memory ring
    (:mod:`exo_hil.can.vbus.ring`) and each other member is woken through its FIFO:
    one hand-over, no broker in between. While the channel has fault injection or
    timing fidelity configured, frames go through the broker instead, which applies
    them. The broker also keeps the membership (who is woken) and the settings; if it
    dies, the bus fails (``CanOperationError``) at its next wait for a frame.

    Parameters
    ----------
    channel
        Channel name (any string; ``"vcan0"`` by default). Every frame sent on a
        channel reaches every other client of that channel.
    receive_own_messages
        Also receive the frames this bus sends (``is_rx`` False on them).
    fd
        Whether this client sends and receives CAN FD frames; without it, as a
        SocketCAN socket that did not enable FD, it receives none.
    vbus_dir
        Rendezvous directory; default ``$EXOHIL_VBUS_DIR`` or the per-user one.
    autostart
        Start a broker if none is running (default True).
    spin_s
        How long a wait for a frame spins on the ring before it sleeps (default 0:
        sleep at once). A sender wakes only members that sleep, so a receiver that
        spins through the other side's turn costs neither side a wake-up (on this
        project's VM ≈ 90 µs each across the cores); the price is the CPU of the spin.
        Settable later as the attribute of the same name.
    spin_max_s
        With a value above ``spin_s``: the spin adapts to the other side's turns (as
        long as most of the last waits took, up to this cap; :mod:`.spin`), for a
        lockstep peer whose turn is longer than ``spin_s``. Default 0: fixed. Settable
        later as the attribute of the same name.
    """

    def __init__(
        self,
        channel: Any = "vcan0",
        can_filters: Any = None,
        receive_own_messages: bool = False,
        fd: bool = True,
        vbus_dir: str | os.PathLike[str] | None = None,
        autostart: bool = True,
        spin_s: float = 0.0,
        spin_max_s: float = 0.0,
        **kwargs: Any,
    ) -> None:
        name = str(channel if channel is not None else "vcan0")
        for what, value in (("spin_s", spin_s), ("spin_max_s", spin_max_s)):
            if not (isinstance(value, int | float) and 0.0 <= value < float("inf")):
                raise ValueError(f"exovcan: {what} must be a number of seconds >= 0, got {value!r}")
        self._spin = SpinBudget(float(spin_s), float(spin_max_s))
        self._sock: socket.socket | None = None
        self._ring: Ring | None = None
        directory = protocol.vbus_dir(vbus_dir)
        fifo = directory / f"k{os.getpid()}-{next(_fifo_ids)}-{os.urandom(3).hex()}"
        os.mkfifo(fifo, 0o600)
        self._fifo = fifo
        # read-write: the FIFO never reports end-of-file, and writers can always open it
        self._kick_r = os.open(fifo, os.O_RDWR | os.O_NONBLOCK | os.O_CLOEXEC)
        try:
            sock, reply = protocol.connect(
                {
                    "op": "hello",
                    "role": "bus",
                    "channel": name,
                    "own": bool(receive_own_messages),
                    "fd": bool(fd),
                    "fifo": fifo.name,
                },
                vbus_dir,
                autostart=autostart,
            )
        except BaseException:
            self._close_fifo()
            raise
        self._sock = sock
        self._send = sock.send
        try:
            ring = Ring(directory / str(reply["ring"]))
            ring.check()
        except (OSError, ValueError, KeyError) as err:
            sock.close()
            self._close_fifo()
            raise can.CanInitializationError(f"exovcan: cannot map the channel: {err}") from err
        self._ring = ring
        self._slot = int(reply["slot"])
        self._read_seq = int(reply["start"])
        self._gen = -1
        self._kicks: dict[str, int] = {}  # FIFO name -> write end, of every member woken
        self._kick_fds: list[tuple[int, int]] = []  # (slot, FIFO write end) of each
        #: asleep in the slot's sense for good: someone waits on fileno() (a python-can
        #: Notifier on an event loop) without going through this bus's own wait
        self._always_woken = False
        self._receivers = (0, 0)  # copies of a classic / an FD frame
        self._lost = 0
        self._poll = select.poll()
        self._poll.register(self._kick_r, select.POLLIN)
        # the broker sends nothing unasked: this socket wakes a wait only when it dies
        self._sock_fd = sock.fileno()
        self._poll.register(self._sock_fd, select.POLLIN)
        self._channel_name = name
        self._backlog: collections.deque[can.Message] = collections.deque()
        self._fd = bool(fd)
        self._own = bool(receive_own_messages)
        self._can_protocol = CanProtocol.CAN_FD if fd else CanProtocol.CAN_20
        self.channel_info = f"exovcan channel {name!r} (broker pid {reply.get('pid')})"
        super().__init__(channel=name, can_filters=can_filters, **kwargs)

    @property
    def spin_s(self) -> float:
        """The fixed spin of a wait (the adaptive one's floor) [s]."""
        return self._spin.base_s

    @spin_s.setter
    def spin_s(self, seconds: float) -> None:
        self._spin = SpinBudget(seconds, self._spin.max_s)

    @property
    def spin_max_s(self) -> float:
        """The adaptive spin's cap [s] (at most :attr:`spin_s`: a fixed spin)."""
        return self._spin.max_s

    @spin_max_s.setter
    def spin_max_s(self, seconds: float) -> None:
        self._spin = SpinBudget(self._spin.base_s, seconds)

    @property
    def spin_budget_s(self) -> float:
        """The spin of the next wait [s] (fixed, or adapted to the last waits)."""
        return self._spin.budget()

    def _close_fifo(self) -> None:
        with contextlib.suppress(OSError):
            os.close(self._kick_r)
        with contextlib.suppress(OSError):
            self._fifo.unlink()

    # -- sending --------------------------------------------------------------------
    def _refresh(self, ring: Ring, gen: int) -> None:
        """Under the lock: the members to wake and count, after a membership change."""
        members = ring.members()
        wanted: dict[str, int] = {}
        kick_slots: list[tuple[int, int]] = []
        n_classic = n_fd = 0
        for slot, _own, can_fd, fifo in members:
            if slot == self._slot and not self._own:
                continue
            n_classic += 1
            n_fd += can_fd
            fd = self._kicks.pop(fifo, None)
            if fd is None:
                try:
                    fd = os.open(
                        self._fifo.parent / fifo, os.O_WRONLY | os.O_NONBLOCK | os.O_CLOEXEC
                    )
                except OSError:
                    continue  # gone meanwhile: the broker will take it off the table
                if not stat.S_ISFIFO(os.fstat(fd).st_mode):
                    os.close(fd)
                    continue
            wanted[fifo] = fd
            kick_slots.append((slot, fd))
        for fd in self._kicks.values():
            os.close(fd)
        self._kicks = wanted
        self._kick_fds = kick_slots
        self._receivers = (n_classic, n_fd)
        self._gen = gen

    def _transmit(self, msgs: Sequence[can.Message]) -> None:
        if self._sock is None or self._ring is None:
            raise can.CanOperationError("exovcan: bus is shut down")
        frames = []
        flags_of, fd_ok = protocol.frame_flags, self._fd
        n_fd_frames = 0
        for msg in msgs:
            flags = flags_of(msg)
            if flags & F_FD:
                if not fd_ok:
                    raise can.CanOperationError(
                        "exovcan: CAN FD frame on a bus opened with fd=False"
                    )
                n_fd_frames += 1
            frames.append(
                (flags, msg.arbitration_id, msg.dlc, msg.timestamp or time.time(), bytes(msg.data))
            )
        ring = self._ring
        asleep: list[int] = []
        ring.lock()
        try:
            gen, mode, _, _ = ring.generation_mode()
            if gen != self._gen and mode != MODE_BROKER:  # the broker wakes them itself
                self._refresh(ring, gen)
            if mode != MODE_BROKER:
                n_classic, n_fd = self._receivers
                delivered = n_fd * n_fd_frames + n_classic * (len(frames) - n_fd_frames)
                ring.append(frames, self._slot, delivered, True)
                # under the lock: a member that sets its waiting byte after this looks
                # at the write sequence after it too (see ring's module docstring)
                waiting = ring.waiting
                asleep = [fd for slot, fd in self._kick_fds if waiting(slot)]
        finally:
            ring.unlock()
        if mode == MODE_BROKER:  # faults or timing: the broker applies them
            packets = [protocol.pack_frame(m) for m in msgs]
            try:
                self._send(packets[0] if len(packets) == 1 else protocol.pack_batch(packets))
            except OSError as err:
                raise can.CanOperationError(f"exovcan: send failed: {err}") from err
            return
        for fd in asleep:
            try:
                os.write(fd, b"\0")
            except BlockingIOError:
                pass  # its FIFO is full of wake-ups: it is awake already
            except OSError:
                pass  # gone: the broker takes it off the table

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        self._transmit((msg,))

    def send_batch(self, msgs: Sequence[can.Message]) -> None:
        """Send several frames in one hand-over (delivered in order, back to back)."""
        if msgs:
            self._transmit(msgs)

    # -- receiving ------------------------------------------------------------------
    def _fill(self) -> bool:
        """Move the frames the ring has for us into the backlog; True if any."""
        ring = self._ring
        if ring is None:
            raise can.CanOperationError("exovcan: bus is shut down")
        end = ring.write_seq()
        start = self._read_seq
        if end <= start:  # (never below: a guard against a torn read all the same)
            return False
        if end - start > CAPACITY:
            self._overrun(end - start - CAPACITY)
            start = end - CAPACITY
        entries = ring.read(start, end)
        lapped = ring.write_seq() - start - CAPACITY  # overwritten while we read
        if lapped > 0:
            self._overrun(lapped)
            entries = entries[lapped:]
        self._read_seq = end
        me, own, fd, channel = self._slot, self._own, self._fd, self._channel_name
        out = self._backlog
        for sender, flags, arb, dlc, ts, data in entries:
            if sender == me and not own:
                continue
            if flags & F_FD and not fd:
                continue  # as SocketCAN: no FD frame to a socket that did not enable FD
            out.append(received(flags, arb, dlc, ts, data, channel, sender != me))
        return True

    def _overrun(self, lost: int) -> None:
        self._lost += lost
        _log.warning(
            "exovcan %r: %d frame(s) lost, this bus fell more than %d frames behind",
            self._channel_name,
            lost,
            CAPACITY,
        )

    def _wait(self, timeout: float | None) -> bool:
        """Wait until the backlog has a frame (False on timeout): spin on the ring for
        up to :attr:`spin_budget_s`, then sleep on the wake-up FIFO."""
        backlog = self._backlog
        if backlog or (self._fill() and backlog):
            return True
        if timeout is not None and timeout <= 0.0:  # a look, no wait: nothing to arm
            if self._always_woken:  # its waiter selects on the FIFO: keep it drained
                with contextlib.suppress(BlockingIOError):
                    os.read(self._kick_r, 4096)
            # (else the FIFO holds at most the spare wake-ups of the last sleep: the
            # next sleep drains them first)
            return bool(self._fill() and backlog)
        ring = self._ring
        if ring is None:
            raise can.CanOperationError("exovcan: bus is shut down")
        start = time.monotonic()
        deadline = None if timeout is None else start + timeout
        budget = self._spin
        spin = budget.budget()
        if deadline is not None:
            spin = min(spin, timeout or 0.0)
        if spin > 0.0:
            write_seq, clock, until = ring.write_seq, time.monotonic, start + spin
            give_way = os.sched_yield
            while clock() < until:
                if write_seq() > self._read_seq and self._fill() and backlog:
                    budget.note(clock() - start)
                    return True
                # the other side may share this core: let it run (on a core of its
                # own, or under SCHED_FIFO alone on this one, this returns at once)
                give_way()
        if self._sleep(ring, deadline):
            budget.note(time.monotonic() - start)
            return True
        budget.note(time.monotonic() - start)  # a timeout: as long a turn as that
        return False

    def _sleep(self, ring: Ring, deadline: float | None) -> bool:
        """Sleep on the wake-up FIFO until the backlog has a frame (False at ``deadline``)."""
        backlog = self._backlog
        slot = self._slot
        while True:
            # wake-ups first, then the ring: a frame written after this read kicks again
            with contextlib.suppress(BlockingIOError):
                os.read(self._kick_r, 4096)
            if self._sleep_or_fill(ring, slot):
                if backlog:
                    return True
                continue  # frames, none for this bus (its own, FD on a classic bus)
            if deadline is None:
                ms = -1
            else:
                left = deadline - time.monotonic()
                if left <= 0:
                    self._awake(ring, slot)
                    return False
                ms = int(left * 1000 + 0.999)
            events = self._poll.poll(ms)
            self._awake(ring, slot)
            for fd, _ in events:
                if fd == self._sock_fd:
                    self._check_broker()
            if self._fill() and backlog:
                return True
            if not events and deadline is not None and time.monotonic() >= deadline:
                return False

    def _sleep_or_fill(self, ring: Ring, slot: int) -> bool:
        """Mark this member asleep unless the ring has moved on (then read it: True)."""
        ring.lock()
        try:
            ring.set_waiting(slot, True)
            moved = ring.write_seq() > self._read_seq
        finally:
            ring.unlock()
        if moved:
            self._awake(ring, slot)
            return self._fill()
        return False

    def _awake(self, ring: Ring, slot: int) -> None:
        if not self._always_woken:
            ring.set_waiting(slot, False)

    def _check_broker(self) -> None:
        """Raise CanOperationError if the broker's connection is gone (the bus has
        lost its membership and settings: a failed bus, as an adapter unplugged)."""
        sock = self._sock
        if sock is None:
            raise can.CanOperationError("exovcan: bus is shut down")
        try:
            pkt = sock.recv(65536, socket.MSG_DONTWAIT)
        except BlockingIOError:
            return
        except OSError as err:
            raise can.CanOperationError(f"exovcan: the broker connection failed: {err}") from err
        if not pkt:
            raise can.CanOperationError("exovcan: the broker closed the connection")

    def recv(self, timeout: float | None = None) -> can.Message | None:
        """The next frame. Without filters it skips python-can's filter and timeout
        loop (which costs more than the receive itself); with them it goes through it."""
        if self._filters is None:
            if self._backlog or self._wait(timeout):
                return self._backlog.popleft()
            return None
        return super().recv(timeout)

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        if self._wait(timeout):
            return self._backlog.popleft(), False
        return None, False

    def recv_batch(self, timeout: float | None = 0.0) -> list[can.Message]:
        """Every frame already received, waiting up to ``timeout`` for the first;
        python-can's filters apply."""
        if not self._wait(timeout):
            return []
        self._fill()
        frames = list(self._backlog)
        self._backlog.clear()
        if self._filters is not None:
            frames = [m for m in frames if self._matches_filters(m)]
        return frames

    @property
    def frames_lost(self) -> int:
        """Frames this bus lost by falling more than the ring's capacity behind."""
        return self._lost

    def fileno(self) -> int:
        """The wake-up FIFO: readable when frames came. Whoever waits on it instead of
        :meth:`recv` is woken by every sender from now on."""
        if self._sock is None or self._ring is None:
            return -1
        if not self._always_woken:
            self._always_woken = True
            ring = self._ring
            ring.lock()
            try:
                ring.set_waiting(self._slot, True)
            finally:
                ring.unlock()
        return self._kick_r

    def shutdown(self) -> None:
        if self._sock is not None:
            try:
                self._sock.close()
            finally:
                self._sock = None
                for fd in self._kicks.values():
                    with contextlib.suppress(OSError):
                        os.close(fd)
                self._kicks = {}
                self._kick_fds = []
                if self._ring is not None:
                    self._ring.close()
                    self._ring = None
                self._close_fifo()
        super().shutdown()

    @staticmethod
    def _detect_available_configs() -> list[can.typechecking.AutoDetectedConfig]:
        return [{"interface": "exovcan", "channel": "vcan0"}]
