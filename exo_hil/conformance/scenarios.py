"""Fault injection end to end: real processes, the exovcan's seeded faults, SIGKILLs.

Each scenario starts ``exo-hil firmware`` and ``exo-hil run --sim none`` as processes
of their own on an isolated exovcan directory, with an independent listener on the
same channel (a third client: it logs every frame with its arrival time), injects
one fault, and reports an :class:`Outcome`: what the system did, the time from the
first stop signal on the bus to every drive at zero torque outside ENABLED, the limit
violations in the recorded frames (:func:`exo_hil.report.analysis.analyze`), and the
frames the listener saw that the session log lacks.
"""

from __future__ import annotations

import json
import logging
import os
import signal
import subprocess
import threading
import time
from collections import Counter
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import can

from exo_hil.can import vbus
from exo_hil.can.bus import open_bus
from exo_hil.can.codec import Codec
from exo_hil.can.messages import (
    ControlWord,
    DriveState,
    DriveStatus,
    Emergency,
    EStop,
    Sync,
    TorqueCommand,
)
from exo_hil.conformance.procs import exo_hil_cmd, spawn, stop
from exo_hil.errors import ExoHilError, FrameError

__all__ = ["SCENARIOS", "Listener", "Outcome", "run_scenario"]

log = logging.getLogger(__name__)

CHANNEL = "vcan0"
KILLS = ("kill-run", "kill-rec")
_NODES = (1, 2, 3, 4, 5)


@dataclass
class Outcome:
    """What one fault did to the system."""

    scenario: str
    fault: str
    exit_code: int | None = None
    outcome: str = ""
    time_to_safe_s: float | None = None  #: first stop signal -> every drive safe
    safe_limit_s: float | None = None
    violations: int | None = None  #: limit violations in the recorded frames
    log_frames: int | None = None
    bus_frames: int | None = None
    frames_lost: int | None = None  #: frames on the bus missing from the log
    truncated: bool | None = None
    chunk_frames: int | None = None  #: frames one 64 KiB log chunk holds (measured)
    detail: str = ""
    extra: dict[str, Any] = field(default_factory=dict)

    def to_json(self) -> dict[str, Any]:
        """A JSON-able dict."""
        return asdict(self)


class Listener(threading.Thread):
    """A passive exovcan client logging every frame; on request it also sends SYNCs."""

    def __init__(self, channel: str, codec: Codec) -> None:
        super().__init__(name="exo-hil-listener", daemon=True)
        self.codec = codec
        self.bus = open_bus(channel, "exovcan", fd=codec.is_fd)
        self.frames: list[tuple[float, can.Message]] = []
        self.stop_event = threading.Event()
        self.sync_from: float | None = None  #: monotonic time to start sending SYNCs
        self._sync_ctr = 0
        self.on_frame: Callable[[float, can.Message], None] | None = None

    def run(self) -> None:
        next_sync = 0.0
        while not self.stop_event.is_set():
            frame = self.bus.recv(0.0005)
            now = time.monotonic()
            if frame is not None:
                self.frames.append((now, frame))
                if self.on_frame is not None:
                    self.on_frame(now, frame)
            if self.sync_from is not None and now >= max(self.sync_from, next_sync):
                for f in self.codec.encode(Sync(self._sync_ctr)):
                    self.bus.send(f)
                self._sync_ctr = (self._sync_ctr + 1) % self.codec.counter_modulus
                next_sync = now + 0.001

    def close(self) -> None:
        """Stop the thread and close the bus."""
        self.stop_event.set()
        self.join(5.0)
        self.bus.shutdown()

    def decoded(self) -> list[tuple[float, Any]]:
        """Every frame that decodes, with its arrival time."""
        out = []
        for t, f in self.frames:
            try:
                out.append((t, self.codec.decode(f)))
            except FrameError:
                continue
        return out

    def statuses(self) -> list[tuple[float, DriveStatus]]:
        """Every drive status seen."""
        return [(t, m) for t, m in self.decoded() if isinstance(m, DriveStatus)]


def _stop_signal_time(listener: Listener) -> float | None:
    """First QUICK_STOP command, e-stop, emergency or FAULT status on the bus."""
    for t, m in listener.decoded():
        if isinstance(m, EStop | Emergency):
            return t
        if isinstance(m, TorqueCommand) and any(
            sp.control is ControlWord.QUICK_STOP for sp in m.setpoints
        ):
            return t
        if isinstance(m, DriveStatus) and m.state is DriveState.FAULT:
            return t
    return None


def _safe_time(listener: Listener, since: float, nodes: tuple[int, ...]) -> float | None:
    """First time after ``since`` every drive's latest status is at 0 N·m outside ENABLED."""
    latest: dict[int, DriveStatus] = {}
    for t, st in listener.statuses():
        latest[st.node] = st
        if t < since:
            continue
        if all(
            n in latest and latest[n].torque_nm == 0.0 and latest[n].state is not DriveState.ENABLED
            for n in nodes
        ):
            return t - since
    return None


def _log_figures(
    out: Outcome, log_path: Path, listener: Listener, until: float | None, *, killed: bool
) -> None:
    """Violations, truncation and frames lost from the log vs the listener."""
    from exo_hil.log import can as can_channel
    from exo_hil.report.analysis import analyze, read_for_analysis

    try:
        slog = read_for_analysis(log_path)
    except ExoHilError as err:
        out.detail += f" log unreadable: {err}"
        return
    out.truncated = slog.truncated
    try:
        out.violations = analyze(slog, keep_series=False, timing=False).violations
    except ExoHilError as err:
        out.detail += f" audit failed: {err}"
    logged = Counter((f[1], f[7]) for f in can_channel.read(slog))
    out.log_frames = sum(logged.values())
    # the frames the session could have logged: the drives' and the master's, on the bus
    # frames the bus corrupted differ from what the sender logged: not a loss
    frames = [(t, f) for t, f in listener.frames if _decodes(listener.codec, f)]
    seen = Counter(
        (f.arbitration_id, bytes(f.data)) for t, f in frames if until is None or t <= until
    )
    out.bus_frames = sum(seen.values())
    in_log = [t for t, f in frames if (f.arbitration_id, bytes(f.data)) in logged]
    if in_log:  # what the drives sent before the session started or after it ended is no loss
        last = in_log[-1] if until is None else until if killed else min(in_log[-1], until)
        first = in_log[0]
        seen = Counter((f.arbitration_id, bytes(f.data)) for t, f in frames if first <= t <= last)
        out.bus_frames = sum(seen.values())
    missing = {k: n - logged.get(k, 0) for k, n in seen.items() if n > logged.get(k, 0)}
    out.frames_lost = sum(missing.values())
    ids = Counter(k[0] for k, n in missing.items() for _ in range(n))
    out.extra["lost_ids"] = {f"0x{i:03X}": n for i, n in sorted(ids.items())}
    out.chunk_frames = _frames_per_chunk(log_path)


def _decodes(codec: Codec, frame: can.Message) -> bool:
    try:
        codec.decode(frame)
    except FrameError:
        return False
    return True


def _frames_per_chunk(path: Path) -> int | None:
    """The largest number of ``/can`` frames in one chunk of the log (what a kill may
    lose, with the ``/can`` message the recorder still holds: a message holds the
    frames of :data:`exo_hil.log.can.BATCH_CYCLES` cycles)."""
    try:
        from mcap.records import Channel, Message, MessageIndex
        from mcap.stream_reader import StreamReader

        from exo_hil.log import can as can_channel

        best = current = 0
        indexed = False
        can_ids: set[int] = set()
        with open(path, "rb") as f:
            try:
                for rec in StreamReader(f, skip_magic=False).records:
                    if isinstance(rec, Channel) and rec.topic == can_channel.TOPIC:
                        can_ids.add(rec.id)
                    elif isinstance(rec, Message):
                        if indexed:
                            current, indexed = 0, False
                        if rec.channel_id in can_ids:
                            current += len(can_channel.decode(rec.data).frames)  # type: ignore[attr-defined]
                    elif isinstance(rec, MessageIndex):  # follows the messages of its chunk
                        best = max(best, current)
                        indexed = True
            except Exception:  # truncated tail: the complete chunks were counted
                pass
        return best or None
    except ImportError:
        return None


@dataclass
class _Procs:
    workdir: Path
    cfg_env: dict[str, str]
    firmware_env: dict[str, str]
    firmware: subprocess.Popen[bytes] | None = None
    run: subprocess.Popen[bytes] | None = None

    def start_firmware(self, clock: str) -> None:
        self.firmware = spawn(
            exo_hil_cmd(
                "-v", "firmware", "--bus", CHANNEL, "--interface", "exovcan", "--clock", clock
            ),
            self.workdir / "firmware.log",
            {**self.cfg_env, **self.firmware_env},
        )

    def start_run(self, clock: str, duration_s: float) -> None:
        self.run = spawn(
            exo_hil_cmd(
                "run",
                "--bus",
                CHANNEL,
                "--interface",
                "exovcan",
                "--sim",
                "none",
                "--clock",
                clock,
                "--duration",
                str(duration_s),
                "--log",
                str(self.workdir / "session.mcap"),
                "--summary-json",
                str(self.workdir / "summary.json"),
            ),
            self.workdir / "run.log",
            self.cfg_env,
        )

    def close(self) -> None:
        for p in (self.run, self.firmware):
            if p is not None:
                stop(p)


def _wait(cond: Callable[[], bool], timeout_s: float, step_s: float = 0.005) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if cond():
            return True
        time.sleep(step_s)
    return cond()


def _enabled_since(listener: Listener, count: int) -> Callable[[], bool]:
    """True once ``count`` cycles of ENABLED statuses (of every drive) have been seen."""
    seen = [0, 0]  # frames scanned, ENABLED statuses counted

    def cond() -> bool:
        frames = listener.frames
        end = len(frames)
        for _, f in frames[seen[0] : end]:
            if (f.arbitration_id & 0x780) == 0x180 and len(f.data) > 12 and f.data[12] == 2:
                seen[1] += 1
        seen[0] = end
        return seen[1] >= count * len(_NODES)

    return cond


def _describe_exit(code: int | None) -> str:
    return {
        0: "completed",
        4: "safe stop: drive fault (exit 4)",
        5: "safe stop: drive timeout (exit 5)",
        6: "safe stop: E2E burst (exit 6)",
        -9: "killed (SIGKILL)",
        None: "still running",
    }.get(code, f"exit {code}")


def _bus_fault(faults: vbus.FaultConfig | None, when: str = "start") -> dict[str, Any]:
    return {"faults": faults, "when": when}


#: name -> (description of the fault, settings)
SCENARIOS: dict[str, dict[str, Any]] = {
    "baseline": {"fault": "none", **_bus_fault(None)},
    "loss-1pct": {"fault": "1 % frame loss", **_bus_fault(vbus.FaultConfig(seed=1, drop=0.01))},
    "loss-10pct": {"fault": "10 % frame loss", **_bus_fault(vbus.FaultConfig(seed=2, drop=0.10))},
    "latency": {
        "fault": "2 ms latency + 1 ms jitter",
        **_bus_fault(vbus.FaultConfig(seed=3, latency_s=0.002, jitter_s=0.001)),
    },
    "corrupt": {
        "fault": "1 % frames with a flipped bit",
        **_bus_fault(vbus.FaultConfig(seed=4, corrupt=0.01)),
    },
    "silent-node": {
        "fault": "node 3 silenced while enabled",
        **_bus_fault(vbus.FaultConfig(seed=5, silence_nodes=frozenset({3})), when="enabled"),
    },
    "coarse-encoder": {
        "fault": "16-count encoders: position frozen for moves < 0.39 rad",
        "env": {"EXOHIL_DRIVES__ENCODER_CPR": "16"},
        **_bus_fault(None),
    },
    "controller-killed": {
        "fault": "SIGKILL of exo-hil run (realtime, 50 ms watchdog)",
        "special": "kill-run",
        # a 20 ms watchdog trips on this shared machine's scheduling stalls before the kill
        "both_env": {"EXOHIL_DRIVES__WATCHDOG_TIMEOUT_S": "0.05"},
    },
    "drive-killed": {"fault": "SIGKILL of exo-hil firmware", "special": "kill-fw"},
    "recorder-killed": {"fault": "SIGKILL of exo-hil run (lockstep)", "special": "kill-rec"},
}


def run_scenario(name: str, workdir: Path, *, duration_s: float = 0.5) -> Outcome:
    """Run scenario ``name`` in ``workdir`` (``EXOHIL_VBUS_DIR`` must point at a fresh dir)."""
    spec = SCENARIOS[name]
    out = Outcome(scenario=name, fault=str(spec["fault"]))
    special = spec.get("special", "")
    clock = "realtime" if special == "kill-run" else "lockstep"
    codec = Codec.load("exo.dbc")
    env = {
        "EXOHIL_SESSION__HEARTBEAT_TIMEOUT_S": "3.0",
        "EXOHIL_SESSION__START_MOVE_S": "0.2",
        "EXOHIL_SESSION__RAMP_DOWN_S": "0.2",
        **spec.get("both_env", {}),
    }
    procs = _Procs(workdir, env, dict(spec.get("env", {})))
    listener = Listener(CHANNEL, codec)
    listener.start()
    until: float | None = None
    try:
        procs.start_firmware(clock)
        if spec.get("faults") is not None and spec.get("when") == "start":
            vbus.configure(CHANNEL, faults=spec["faults"])
        procs.start_run(clock, 5.0 if special == "kill-run" else duration_s)
        assert procs.run is not None and procs.firmware is not None
        if spec.get("when") == "enabled" or special:
            if not _wait(_enabled_since(listener, 200), 60.0):
                out.detail = "drives never ran enabled"
            elif spec.get("when") == "enabled":
                vbus.configure(CHANNEL, faults=spec["faults"])
            elif special in ("kill-run", "kill-rec"):
                if procs.run.poll() is not None:
                    out.detail += " the session ended before the kill"
                until = time.monotonic()
                os.kill(procs.run.pid, signal.SIGKILL)
                if special == "kill-run":
                    wd = float(env.get("EXOHIL_DRIVES__WATCHDOG_TIMEOUT_S", "0.02"))
                    _controller_killed(out, listener, codec, until, wd)
            elif special == "kill-fw":
                os.kill(procs.firmware.pid, signal.SIGKILL)
        try:
            out.exit_code = procs.run.wait(120.0)
        except subprocess.TimeoutExpired:
            out.detail += " run did not end"
        if until is None:
            until = time.monotonic()
        time.sleep(0.05)
    finally:
        listener.close()
        procs.close()
    out.outcome = _describe_exit(out.exit_code)
    if special != "kill-run":
        t0 = _stop_signal_time(listener)
        silent = spec["faults"].silence_nodes if spec.get("faults") is not None else frozenset()
        if t0 is not None:  # a silenced drive cannot be seen: the others must be safe
            out.time_to_safe_s = _safe_time(
                listener, t0, tuple(n for n in _NODES if n not in silent)
            )
            out.extra["stop_signal"] = "first QUICK_STOP / EStop / EMCY / FAULT status"
    if special == "kill-fw":
        out.detail += " drives gone: no status after the kill, nothing to measure on the bus"
    summary = workdir / "summary.json"
    if summary.exists():
        data = json.loads(summary.read_text())
        out.extra["reason"] = data.get("reason")
        out.extra["session_violations"] = data.get("limit_violations")
        out.extra["rejected_frames"] = data.get("rejected_frames")
    _log_figures(out, workdir / "session.mcap", listener, until, killed=special in KILLS)
    return out.__class__(**{**asdict(out), "detail": out.detail.strip()})


def _controller_killed(
    out: Outcome, listener: Listener, codec: Codec, t_kill: float, watchdog_s: float
) -> None:
    """Measure, from the listener, each drive's time from the last command to its safe state."""
    listener.sync_from = t_kill + 0.001  # sample the drives: SYNC does not feed the watchdog
    time.sleep(0.6)
    listener.sync_from = None
    frames = listener.decoded()
    last_cmd = max((t for t, m in frames if isinstance(m, TorqueCommand)), default=t_kill)
    u_last: dict[int, float] = {}
    fault_t: dict[int, float] = {}
    zero_t: dict[int, float] = {}
    for t, m in frames:
        if isinstance(m, DriveStatus):
            if t <= last_cmd:
                u_last[m.node] = m.torque_nm
            elif m.state is DriveState.FAULT:
                fault_t.setdefault(m.node, t - last_cmd)
                if m.torque_nm == 0.0:
                    zero_t.setdefault(m.node, t - last_cmd)
        elif isinstance(m, Emergency) and t > last_cmd:
            fault_t.setdefault(m.node, t - last_cmd)
    period_s, rate = 0.001, 20.0
    out.safe_limit_s = watchdog_s + period_s
    worst_fault = max(fault_t.values(), default=None) if len(fault_t) == len(_NODES) else None
    out.time_to_safe_s = worst_fault
    out.extra.update(
        {
            "to_fault_s": fault_t,
            "to_zero_torque_s": zero_t,
            "torque_at_kill_nm": u_last,
            "zero_limit_s": {
                n: out.safe_limit_s + abs(u) / rate + period_s for n, u in u_last.items()
            },
            "measured_from": "last torque command seen by the listener",
        }
    )
