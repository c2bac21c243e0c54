"""The drivers of ``tools/bench_log.py``: the capture of one default session's recorder
calls, their replay into a recorder (v2, v1 JSON, ``NullRecorder``) timed in CPU
seconds, and the ``--live`` sessions with and without a Foxglove WebSocket viewer.

- :func:`capture`: the calls of one in-process session, kept by :class:`Capture` in
  place of the session's recorder;
- :func:`replay_v2`, :func:`replay_v1`, :func:`replay_null`: the same calls, in order
  and with the same frame objects, into each recorder (methods bound before the
  clock starts; the process's CPU time, all its threads);
- :func:`live_cycle_times`: sessions alternating without and with a viewer (a plain
  ``websockets`` client in its own process).
"""

from __future__ import annotations

import json
import struct
import tempfile
import time
from collections import defaultdict
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import can
from bench_log_v1 import JsonRecorder, V1Session

from exo_hil.config import load_config
from exo_hil.runtime.recorder import NullRecorder, SessionRecorder

Call = tuple[str, tuple[Any, ...], dict[str, Any]]


class Capture(can.Listener):
    """A recorder that keeps every call the session makes on it."""

    path: Path | None = None
    closed = False
    messages = 0
    live_port: int | None = None

    last: Capture | None = None

    def __init__(self, *args: Any, **kwargs: Any) -> None:  # SessionRecorder's arguments
        self.calls: list[Call] = []
        self._clock: Callable[[], int] | None = None
        Capture.last = self

    def use_clock(self, clock_ns: Callable[[], int]) -> None:
        self._clock = clock_ns

    def on_message_received(self, msg: can.Message) -> None:
        t = self._clock() if self._clock is not None else 0
        self.calls.append(("frame", (t, msg), {}))

    def __getattr__(self, name: str) -> Callable[..., None]:
        if name.startswith("_"):
            raise AttributeError(name)

        def keep(*args: Any, **kwargs: Any) -> None:
            self.calls.append((name, args, kwargs))

        return keep


def capture(duration_s: float) -> list[Call]:
    """The recorder calls of one default in-process session of ``duration_s``."""
    from exo_hil.runtime import runner
    from exo_hil.runtime.runner import RunOptions, run_session

    real = getattr(runner, "SessionRecorder")  # noqa: B009 - replaced for the capture
    setattr(runner, "SessionRecorder", Capture)  # noqa: B010
    try:
        cfg = load_config(None, overrides={"timing.duration_s": duration_s}, environ={})
        with tempfile.TemporaryDirectory() as d:
            result = run_session(cfg, RunOptions(log_path=Path(d) / "x.mcap", sim="inprocess"))
    finally:
        setattr(runner, "SessionRecorder", real)  # noqa: B010
    assert result.exit_code == 0, result.reason
    cap = Capture.last
    assert cap is not None
    # the metadata and attachments are the same fixed cost for both: leave them out
    return [c for c in cap.calls if c[0] not in ("add_metadata", "add_attachment", "close")]


Op = tuple[Callable[..., None], tuple[Any, ...], dict[str, Any], int]


def _replay(ops: list[Op], now: list[int]) -> float:
    """CPU seconds of the calls ``ops`` (bound before the clock starts, so that only
    the recorder's own work is timed, not the look-up of its methods)."""
    t0 = time.process_time()
    for fn, args, kwargs, t in ops:
        now[0] = t
        if kwargs:
            fn(*args, **kwargs)
        else:
            fn(*args)
    return time.process_time() - t0


def replay_v2(
    calls: list[Call], path: Path, joints: Sequence[str], compression: str = "zstd"
) -> float:
    """CPU seconds to write ``calls`` with the v2 recorder (including finishing the file)."""
    now = [0]
    rec = SessionRecorder(path, joints, clock_ns=lambda: now[0], compression=compression)
    frame = rec.on_message_received
    ops: list[Op] = [
        (frame, (args[1],), {}, args[0])
        if name == "frame"
        else (getattr(rec, name), args, kwargs, now[0])
        for name, args, kwargs in calls
    ]
    ops.append((rec.close, (), {}, 0))
    return _replay(ops, now)


def profile_v2(
    calls: list[Call], path: Path, joints: Sequence[str], compression: str = "zstd"
) -> list[tuple[float, float, str]]:
    """cProfile over one v2 replay: per function of the recorder's path (the
    replay's own loop left out), its calls per cycle and its own time per cycle [µs,
    under the profiler, which inflates Python calls more than C ones], most calls
    first."""
    import cProfile
    import pstats

    cycles = max(1, sum(1 for name, _, _ in calls if name == "timing"))
    profiler = cProfile.Profile()
    profiler.enable()
    replay_v2(calls, path, joints, compression)
    profiler.disable()
    stats: Any = pstats.Stats(profiler)
    rows = []
    for (file, _, name), (_, ncalls, own_s, _, _) in stats.stats.items():
        if Path(file).name.startswith("bench_log"):
            continue
        where = f"{Path(file).name}:{name}" if file != "~" else name
        rows.append((ncalls / cycles, own_s / cycles * 1e6, where))
    return sorted(rows, key=lambda row: -row[0])


def replay_null(calls: list[Call]) -> float:
    """CPU seconds of the same calls into :class:`NullRecorder` (``--log none``): what
    the session pays for calling a recorder at all, and this replay's own loop."""
    now = [0]
    rec = NullRecorder()
    ops: list[Op] = [
        (rec.on_message_received, (args[1],), {}, args[0])
        if name == "frame"
        else (getattr(rec, name), args, kwargs, now[0])
        for name, args, kwargs in calls
    ]
    ops.append((rec.close, (), {}, 0))
    return _replay(ops, now)


def replay_v1(calls: list[Call], path: Path, joints: Sequence[str]) -> float:
    """CPU seconds to write ``calls`` with the v1 JSON recorder (including finishing)."""
    now = [0]
    rec = JsonRecorder(path, joints, clock_ns=lambda: now[0])
    session = V1Session(rec)
    frame = rec.on_message_received
    ops: list[Op] = [
        (frame, (args[1],), {}, args[0])
        if name == "frame"
        else (
            getattr(rec if name in ("joint_state", "event") else session, name),
            args,
            kwargs,
            0,
        )
        for name, args, kwargs in calls
    ]
    ops.append((rec.close, (), {}, 0))
    return _replay(ops, now)


def _viewer(port: int, stop: Any, out: Any) -> None:
    """A Foxglove WebSocket client (its own process, as the Foxglove app is): it
    subscribes to every channel the server advertises until ``stop`` is set, then
    puts on ``out`` the messages received per topic and how many of ``/joint_states``
    decoded as Foxglove's ``foxglove.JointStates``."""
    import asyncio

    import websockets
    from foxglove_schemas_protobuf.JointStates_pb2 import JointStates

    got: dict[str, int] = defaultdict(int)
    decoded = [0]

    async def run() -> None:
        for _ in range(1000):
            try:
                ws = await websockets.connect(
                    f"ws://127.0.0.1:{port}",
                    subprotocols=[websockets.Subprotocol("foxglove.sdk.v1")],
                    max_size=None,
                )
                break
            except OSError:
                await asyncio.sleep(0.02)
        else:
            return
        topics: dict[int, str] = {}  # subscription id (= channel id) -> topic
        async with ws:
            while not stop.is_set():
                try:
                    msg = await asyncio.wait_for(ws.recv(), 0.2)
                except TimeoutError:
                    continue
                except websockets.ConnectionClosed:
                    return
                if isinstance(msg, bytes):  # opcode 1, subscription id, timestamp, payload
                    if msg[0] == 1:
                        (sub,) = struct.unpack_from("<I", msg, 1)
                        topic = topics.get(sub, "?")
                        got[topic] += 1
                        if topic == "/joint_states" and JointStates.FromString(msg[13:]).joints:
                            decoded[0] += 1
                    continue
                op = json.loads(msg)
                if op.get("op") == "advertise":
                    new = [c for c in op["channels"] if c["id"] not in topics]
                    topics.update({c["id"]: c["topic"] for c in new})
                    subs = [{"id": c["id"], "channelId": c["id"]} for c in new]
                    await ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))

    asyncio.run(run())
    out.put((dict(got), decoded[0]))


def live_cycle_times(duration_s: float, rounds: int) -> list[tuple[str, float, float, Any]]:
    """Per in-process session without and with a viewer subscribed to every channel
    of ``--live`` (``rounds`` pairs, in the order AB BA AB …, after one warm-up session
    that is not counted, so that a drift of the machine falls on both sides): the run
    phase's wall time per cycle [µs], the session process's CPU time per cycle [µs]
    (the whole session: the SDK's sending threads count, the viewer's own process does
    not), and what the viewer received. Rows ``2k`` and ``2k + 1`` are pair ``k``."""
    import multiprocessing
    import socket

    from exo_hil.runtime.runner import RunOptions, run_session

    mp = multiprocessing.get_context("spawn")
    cfg = load_config(None, overrides={"timing.duration_s": duration_s}, environ={})
    out = []
    with tempfile.TemporaryDirectory() as d:
        run_session(cfg, RunOptions(log_path=Path(d) / "warm-up.mcap", sim="inprocess"))
        for k in range(rounds):
            order = ("no viewer", "viewer") if k % 2 == 0 else ("viewer", "no viewer")
            for label in order:
                live = None
                proc = stop = queue = None
                if label == "viewer":
                    with socket.socket() as sock:
                        sock.bind(("127.0.0.1", 0))
                        port = int(sock.getsockname()[1])
                    live = ("127.0.0.1", port)
                    stop, queue = mp.Event(), mp.Queue()
                    proc = mp.Process(target=_viewer, args=(port, stop, queue))
                    proc.start()
                path = Path(d) / f"{label[:2]}{k}.mcap"
                cpu0 = time.process_time()
                result = run_session(cfg, RunOptions(log_path=path, sim="inprocess", live=live))
                cpu = time.process_time() - cpu0
                received: Any = None
                if proc is not None and stop is not None and queue is not None:
                    stop.set()
                    received = queue.get(timeout=60)
                    proc.join(30)
                assert result.exit_code == 0, result.reason
                cycles = max(result.run_cycles, 1)
                out.append(
                    (
                        label,
                        result.run_wall_s / cycles * 1e6,
                        cpu / cycles * 1e6,
                        received,
                    )
                )
    return out
