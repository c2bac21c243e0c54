"""The ``exovcan`` broker: one process relaying CAN frames between Unix-socket clients.

Run as ``python -m exo_hil.can.vbus.broker [--dir D] [--grace S] [--detach]``;
clients start it on first use (:func:`exo_hil.can.vbus.protocol.connect`). It is a
single-threaded ``selectors`` loop, so every frame of a channel reaches the other
members in one global order (the order the broker read them). It holds
``broker.lock`` for its whole life (so at most one broker per directory) and exits
``grace`` seconds (default 2) after its last client left.

Per channel it keeps statistics, applies fault injection
(:class:`~exo_hil.can.vbus.faults.FaultInjector`) and, when timing fidelity is on,
serializes frames at the configured bit rates with arbitration by id.
"""

from __future__ import annotations

import argparse
import collections
import contextlib
import fcntl
import heapq
import itertools
import json
import logging
import os
import selectors
import signal
import socket
import struct
import sys
import time
from pathlib import Path
from typing import Any

from exo_hil.can.busload import frame_bits
from exo_hil.can.vbus.faults import Action, FaultConfig, FaultInjector, TimingConfig
from exo_hil.can.vbus.protocol import (
    F_BRS,
    F_ERR,
    F_EXT,
    F_FD,
    F_OWN,
    HEADER,
    KIND_BATCH,
    LOCK_NAME,
    SOCK_BUF,
    SOCK_NAME,
    pack_batch,
    split_batch,
    vbus_dir,
)

_log = logging.getLogger(__name__)
_TS = struct.Struct("<d")
_MAX_OUTQ = 200_000


class _Client:
    __slots__ = ("channel", "fd", "outq", "own", "role", "sock", "writing")

    def __init__(self, sock: socket.socket) -> None:
        self.sock = sock
        self.fd = sock.fileno()
        self.channel: _Channel | None = None
        self.own = False
        self.role = ""
        self.outq: collections.deque[bytes] = collections.deque()
        self.writing = False


class _Channel:
    def __init__(self, name: str) -> None:
        self.name = name
        self.members: list[_Client] = []
        self.faults: FaultInjector | None = None
        self.timing = TimingConfig()
        self._bits_cache: dict[tuple[int, int], tuple[int, float]] = {}
        self.pending: dict[int, collections.deque[tuple[float, int, bytes, _Client]]] = {}
        self.bus_free_at = 0.0
        self.last_delivery = 0.0
        self.reset_stats()

    def reset_stats(self) -> None:
        now = time.time()
        self.t0 = now
        self.frames = self.error_frames = self.bits = 0
        self.busy_s = 0.0
        self.delivered = self.dropped = self.silenced = self.corrupted = self.duplicated = 0
        self.max_queue_delay_s = 0.0
        self.buckets: collections.deque[tuple[int, float]] = collections.deque()

    def cost(self, flags: int, length: int) -> tuple[int, float]:
        """(bits, seconds) of a frame on this channel, worst-case, cached."""
        key = (flags & (F_FD | F_BRS | F_EXT), length)
        hit = self._bits_cache.get(key)
        if hit is None:
            fd = bool(flags & F_FD)
            n = min(length, 64 if fd else 8)
            nominal, data = frame_bits(
                n, fd=fd, extended=bool(flags & F_EXT), brs=bool(flags & F_BRS)
            )
            t = self.timing
            hit = (nominal + data, nominal / t.bitrate + data / t.data_bitrate)
            self._bits_cache[key] = hit
        return hit

    def set_timing(self, timing: TimingConfig) -> None:
        self.timing = timing
        self._bits_cache.clear()

    def account(self, flags: int, length: int, now: float) -> float:
        bits, dur = self.cost(flags, length)
        self.frames += 1
        if flags & F_ERR:
            self.error_frames += 1
        self.bits += bits
        self.busy_s += dur
        sec = int(now * 10)
        b = self.buckets
        if b and b[-1][0] == sec:
            b[-1] = (sec, b[-1][1] + dur)
        else:
            b.append((sec, dur))
            while b and b[0][0] <= sec - 10:
                b.popleft()
        return dur

    def stats(self) -> dict[str, Any]:
        now = time.time()
        elapsed = max(now - self.t0, 1e-9)
        sec = int(now * 10)
        recent = sum(d for s, d in self.buckets if s > sec - 10)
        window = min(1.0, elapsed)
        return {
            "channel": self.name,
            "clients": len(self.members),
            "frames": self.frames,
            "error_frames": self.error_frames,
            "bits": self.bits,
            "busy_s": self.busy_s,
            "elapsed_s": elapsed,
            "load": self.busy_s / elapsed,
            "load_1s": recent / window,
            "delivered": self.delivered,
            "dropped": self.dropped,
            "silenced": self.silenced,
            "corrupted": self.corrupted,
            "duplicated": self.duplicated,
            "queued": sum(len(q) for q in self.pending.values()),
            "max_queue_delay_s": self.max_queue_delay_s,
            "faults": self.faults.config.to_json() if self.faults else None,
            "timing": self.timing.to_json(),
        }


class Broker:
    """The relay; ``run()`` returns when idle for ``grace_s`` after the last client."""

    def __init__(self, directory: Path, grace_s: float = 2.0) -> None:
        self.dir = directory
        self.grace_s = grace_s
        self.sel = selectors.DefaultSelector()
        self.clients: dict[int, _Client] = {}
        self.channels: dict[str, _Channel] = {}
        self.timers: list[tuple[float, int, _Channel, bytes, _Client | None, int]] = []
        self._seq = itertools.count()
        self.listener: socket.socket | None = None
        self._lockf: Any = None
        self._dead: list[_Client] = []
        self._coalesce: dict[int, list[bytes]] | None = None

    # -- lifecycle --------------------------------------------------------------
    def acquire(self, wait_s: float = 10.0) -> bool:
        """Take broker.lock (waiting for an exiting broker); False if another lives on."""
        self._lockf = open(self.dir / LOCK_NAME, "a+b")  # noqa: SIM115 - held for life
        deadline = time.monotonic() + wait_s
        while True:
            try:
                fcntl.flock(self._lockf, fcntl.LOCK_EX | fcntl.LOCK_NB)
                break
            except BlockingIOError:
                if time.monotonic() > deadline or self._socket_alive():
                    self._lockf.close()
                    return False
                time.sleep(0.01)
        self._lockf.seek(0)
        self._lockf.truncate()
        self._lockf.write(str(os.getpid()).encode())
        self._lockf.flush()
        path = self.dir / SOCK_NAME
        with contextlib.suppress(FileNotFoundError):
            path.unlink()
        ls = socket.socket(socket.AF_UNIX, socket.SOCK_SEQPACKET)
        ls.bind(str(path))
        os.chmod(path, 0o600)
        ls.listen(256)
        ls.setblocking(False)
        self.listener = ls
        self.sel.register(ls, selectors.EVENT_READ, None)
        return True

    def _socket_alive(self) -> bool:
        s = socket.socket(socket.AF_UNIX, socket.SOCK_SEQPACKET)
        try:
            s.connect(str(self.dir / SOCK_NAME))
        except OSError:
            return False
        finally:
            s.close()
        return True

    def close(self) -> None:
        if self.listener is not None:
            with contextlib.suppress(FileNotFoundError):
                (self.dir / SOCK_NAME).unlink()
            self.sel.unregister(self.listener)
            self.listener.close()
            self.listener = None
        for c in list(self.clients.values()):
            self._drop(c)
        if self._lockf is not None:
            self._lockf.seek(0)
            self._lockf.truncate()
            fcntl.flock(self._lockf, fcntl.LOCK_UN)
            self._lockf.close()
            self._lockf = None

    def stop(self, *_: Any) -> None:
        """Signal handler: leave the loop (``run``'s caller closes the broker)."""
        raise SystemExit(0)

    def run(self) -> None:
        idle_since: float | None = time.monotonic()
        while True:
            timeout = self.grace_s if idle_since is not None else None
            if self.timers:
                wait = self.timers[0][0] - time.time()
                # epoll rounds up to whole ms: poll without sleeping when close.
                wait = 0.0 if wait < 0.0015 else wait - 0.001
                timeout = wait if timeout is None else min(timeout, wait)
            arb_wait = self._next_arbitration()
            if arb_wait is not None:
                timeout = arb_wait if timeout is None else min(timeout, arb_wait)
            for key, _ in self.sel.select(timeout):
                if key.data is None:
                    self._accept()
                elif key.data == "w":
                    self._flush(self.clients[key.fd])
                else:
                    c = self.clients.get(key.fd)
                    if c is not None:
                        self._read(c)
            if self.timers or any(ch.pending for ch in self.channels.values()):
                self._run_timers()
            while self._dead:
                self._drop(self._dead.pop())
            if self.clients:
                idle_since = None
            elif idle_since is None:
                idle_since = time.monotonic()
            elif time.monotonic() - idle_since >= self.grace_s and not self.timers:
                break

    # -- connections ------------------------------------------------------------
    def _accept(self) -> None:
        assert self.listener is not None
        while True:
            try:
                sock, _ = self.listener.accept()
            except BlockingIOError:
                return
            sock.setblocking(False)
            for opt in (socket.SO_SNDBUF, socket.SO_RCVBUF):
                with contextlib.suppress(OSError):
                    sock.setsockopt(socket.SOL_SOCKET, opt, SOCK_BUF)
            c = _Client(sock)
            self.clients[c.fd] = c
            self.sel.register(sock, selectors.EVENT_READ, "r")

    def _drop(self, c: _Client) -> None:
        self.clients.pop(c.fd, None)
        with contextlib.suppress(KeyError, ValueError):
            self.sel.unregister(c.sock)
        ch = c.channel
        if ch is not None and c in ch.members:
            ch.members.remove(c)
            ch.pending.pop(c.fd, None)
        c.channel = None
        c.sock.close()

    def _read(self, c: _Client) -> None:
        sock = c.sock
        for _ in range(256):
            try:
                pkt = sock.recv(65536)
            except BlockingIOError:
                return
            except OSError:
                self._drop(c)
                return
            if not pkt:
                self._drop(c)
                return
            if pkt[0] == 1:
                ch = c.channel
                if ch is not None and HEADER.size <= len(pkt) <= HEADER.size + 64:
                    self._on_frame(ch, c, pkt)
            elif pkt[0] == KIND_BATCH:
                ch = c.channel
                if ch is not None:
                    self._on_batch(ch, c, pkt)
            elif pkt[:1] == b"{":
                self._on_control(c, pkt)
            if self.clients.get(c.fd) is not c:
                return

    # -- frames -----------------------------------------------------------------
    def _on_frame(self, ch: _Channel, sender: _Client, pkt: bytes) -> None:
        now = time.time()
        flags = pkt[1]
        length = len(pkt) - HEADER.size
        ch.account(flags, length, now)
        copies = 1
        delay = 0.0
        if ch.faults is not None:
            arb = struct.unpack_from("<I", pkt, 2)[0]
            action, data, copies, delay = ch.faults.decide(arb, pkt[HEADER.size :])
            if action is Action.DROP:
                ch.dropped += 1
                return
            if action is Action.SILENCE:
                ch.silenced += 1
                return
            if data != pkt[HEADER.size :]:
                ch.corrupted += 1
                pkt = pkt[: HEADER.size] + data
            if copies > 1:
                ch.duplicated += 1
        if ch.timing.realtime:
            arb = struct.unpack_from("<I", pkt, 2)[0]
            q = ch.pending.setdefault(sender.fd, collections.deque())
            for _ in range(copies):
                q.append((now + delay, arb, pkt, sender))
            return
        if delay > 0.0:
            at = max(now + delay, ch.last_delivery)
            ch.last_delivery = at
            for _ in range(copies):
                heapq.heappush(self.timers, (at, next(self._seq), ch, pkt, sender, 0))
            return
        for _ in range(copies):
            self._deliver(ch, pkt, sender)

    def _on_batch(self, ch: _Channel, sender: _Client, pkt: bytes) -> None:
        """Handle each frame of a batch in order; forward them to each client as one
        batch datagram (frames that faults or timing delay still go on their own)."""
        self._coalesce = {}
        try:
            for frame in split_batch(pkt):
                if len(frame) <= HEADER.size + 64:
                    self._on_frame(ch, sender, frame)
        finally:
            pending, self._coalesce = self._coalesce, None
        for fd, packets in pending.items():
            c = self.clients.get(fd)
            if c is not None:
                self._send(c, packets[0] if len(packets) == 1 else pack_batch(packets))

    def _deliver(self, ch: _Channel, pkt: bytes, sender: _Client | None) -> None:
        echo = None
        for m in ch.members:
            if m is sender:
                if not m.own:
                    continue
                if echo is None:
                    echo = pkt[:1] + bytes((pkt[1] | F_OWN,)) + pkt[2:]
                self._send(m, echo)
            else:
                self._send(m, pkt)
        ch.delivered += len(ch.members) - (0 if sender is None or sender.own else 1)

    def _send(self, c: _Client, pkt: bytes) -> None:
        if self._coalesce is not None:
            self._coalesce.setdefault(c.fd, []).append(pkt)
            return
        if c.outq:
            if len(c.outq) > _MAX_OUTQ:
                _log.warning("dropping client %d: %d frames unread", c.fd, len(c.outq))
                c.outq.clear()
                self._dead.append(c)
                return
            c.outq.append(pkt)
            return
        try:
            c.sock.send(pkt)
        except BlockingIOError:
            c.outq.append(pkt)
            if not c.writing:
                c.writing = True
                self.sel.modify(c.sock, selectors.EVENT_READ | selectors.EVENT_WRITE, "w")
        except OSError:
            self._dead.append(c)

    def _flush(self, c: _Client) -> None:
        q = c.outq
        while q:
            try:
                c.sock.send(q[0])
            except BlockingIOError:
                break
            except OSError:
                self._drop(c)
                return
            q.popleft()
        else:
            c.writing = False
            self.sel.modify(c.sock, selectors.EVENT_READ, "r")
        # a writable socket may also have frames to read
        self._read(c)

    # -- timing -----------------------------------------------------------------
    def _next_arbitration(self) -> float | None:
        best: float | None = None
        now = time.time()
        for ch in self.channels.values():
            if not ch.pending:
                continue
            heads = [q[0][0] for q in ch.pending.values() if q]
            if not heads:
                continue
            start = max(ch.bus_free_at, min(heads))
            wait = max(0.0, start - now)
            wait = 0.0 if wait < 0.0015 else wait - 0.001
            best = wait if best is None else min(best, wait)
        return best

    def _run_timers(self) -> None:
        now = time.time()
        for ch in self.channels.values():
            if ch.pending:
                self._arbitrate(ch, now)
        while self.timers and self.timers[0][0] <= now:
            at, _, ch, pkt, sender, stamp = heapq.heappop(self.timers)
            if stamp:
                pkt = pkt[:6] + _TS.pack(at) + pkt[14:]
            if sender is not None and self.clients.get(sender.fd) is not sender:
                sender = None  # left meanwhile (its fd may even be reused)
            self._deliver(ch, pkt, sender)

    def _arbitrate(self, ch: _Channel, now: float) -> None:
        """Serialize pending frames: lowest id among those ready when the bus frees."""
        while True:
            queues = [q for q in ch.pending.values() if q]
            if not queues:
                ch.pending = {k: q for k, q in ch.pending.items() if q}
                return
            start = max(ch.bus_free_at, min(q[0][0] for q in queues))
            if start > now:
                return
            ready = [q for q in queues if q[0][0] <= start]
            q = min(ready, key=lambda q: (q[0][1], q[0][0]))
            arrival, _, pkt, sender = q.popleft()
            _, dur = ch.cost(pkt[1], len(pkt) - HEADER.size)
            end = start + dur
            ch.bus_free_at = end
            ch.max_queue_delay_s = max(ch.max_queue_delay_s, start - arrival)
            heapq.heappush(self.timers, (end, next(self._seq), ch, pkt, sender, 1))

    # -- control ----------------------------------------------------------------
    def _on_control(self, c: _Client, pkt: bytes) -> None:
        try:
            req = json.loads(pkt)
            reply = self._handle(c, req)
        except Exception as err:  # a bad request must not kill the broker
            reply = {"ok": False, "error": f"{type(err).__name__}: {err}"}
        try:
            c.sock.send(json.dumps(reply, separators=(",", ":")).encode())
        except OSError:
            self._drop(c)

    def _channel(self, name: str) -> _Channel:
        ch = self.channels.get(name)
        if ch is None:
            ch = self.channels[name] = _Channel(str(name))
        return ch

    def _handle(self, c: _Client, req: dict[str, Any]) -> dict[str, Any]:
        op = req.get("op")
        if op == "hello":
            c.role = str(req.get("role", "bus"))
            if c.role == "bus":
                ch = self._channel(str(req["channel"]))
                c.channel = ch
                c.own = bool(req.get("own", False))
                ch.members.append(c)
            return {"ok": True, "pid": os.getpid()}
        if op == "configure":
            ch = self._channel(str(req["channel"]))
            if "faults" in req:
                f = req["faults"]
                ch.faults = FaultInjector(FaultConfig.from_json(f)) if f is not None else None
            if req.get("timing") is not None:
                ch.set_timing(TimingConfig(**req["timing"]))
            if req.get("reset_stats"):
                ch.reset_stats()
            return {"ok": True, "stats": ch.stats()}
        if op == "stats":
            return {"ok": True, "stats": self._channel(str(req["channel"])).stats()}
        if op == "reset_stats":
            ch = self._channel(str(req["channel"]))
            ch.reset_stats()
            return {"ok": True, "stats": ch.stats()}
        if op == "channels":
            return {"ok": True, "channels": {k: len(v.members) for k, v in self.channels.items()}}
        if op == "ping":
            return {"ok": True, "pid": os.getpid(), "clients": len(self.clients)}
        return {"ok": False, "error": f"unknown op {op!r}"}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m exo_hil.can.vbus.broker")
    p.add_argument("--dir", default=None, help="rendezvous directory (default: per user)")
    p.add_argument("--grace", type=float, default=2.0, help="idle seconds before exiting")
    p.add_argument("--detach", action="store_true", help="fork into the background")
    args = p.parse_args(argv)
    directory = vbus_dir(args.dir)
    if args.detach and os.fork() > 0:
        os._exit(0)  # the launcher exits; the broker is re-parented
    logging.basicConfig(
        level=logging.INFO, format="%(asctime)s exovcan-broker[%(process)d] %(message)s"
    )
    broker = Broker(directory, grace_s=args.grace)
    if not broker.acquire():
        _log.info("another broker serves %s; exiting", directory)
        return 0
    signal.signal(signal.SIGTERM, broker.stop)
    signal.signal(signal.SIGINT, broker.stop)
    _log.info("serving %s (grace %.1f s)", directory / SOCK_NAME, args.grace)
    try:
        broker.run()
    finally:
        broker.close()
        _log.info("exiting: no clients left")
    return 0


if __name__ == "__main__":
    sys.exit(main())


__all__ = ["Broker", "main"]
