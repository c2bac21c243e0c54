"""Assembling a session from a configuration: bus, codec, drives, controller, log.

:func:`run_session` is what ``exo-hil run`` calls. It owns every resource it opens
(bus, recorder, the virtual exoskeleton's process) and releases them whatever
happens, so the log is always finalized and no process is left behind.
"""

from __future__ import annotations

import contextlib
import logging
import os
import select
import signal
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from types import FrameType

import can

from exo_hil.can.batch import set_spin
from exo_hil.can.codec import Codec
from exo_hil.can.errors import FrameError
from exo_hil.config import config_to_dict, dump_toml
from exo_hil.config.schema import Config
from exo_hil.errors import (
    ConfigError,
    ExoHilError,
    SecondMasterError,
    SessionError,
)
from exo_hil.keys import installation_key
from exo_hil.log.robot import display_urdf
from exo_hil.profiles import drive_profile
from exo_hil.runtime.clock import make_clock, pin_lockstep, realtime_os, wait_spin
from exo_hil.runtime.controllers import build_controller
from exo_hil.runtime.monitor import LISTEN_S
from exo_hil.runtime.process import READY_LINE
from exo_hil.runtime.recorder import NullRecorder, SessionRecorder
from exo_hil.runtime.session import Session, SessionResult

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class RunOptions:
    """Options of a run that are not configuration (where the log goes, …)."""

    log_path: Path | None  #: None: no log
    sim: str = "process"
    firmware_log: Path | None = None
    firmware_args: tuple[str, ...] = ()  #: extra ``exo-hil firmware`` arguments (tests)
    #: a command the firmware's command line is run under (``nice -n 5``, ``taskset``, …)
    firmware_prefix: tuple[str, ...] = ()
    #: how long the spawned virtual exoskeleton may take to report that it is ready
    #: (its start-up: imports, the model, the bus); the heartbeat wait starts after it
    ready_timeout_s: float = 120.0
    live: tuple[str, int] | None = None  #: (host, port) of the live view; None: off
    #: ``sim="inprocess"``: the drives as the compiled bank (True), as scalar drives
    #: (False), or the exoskeleton's choice (None: scalar in lockstep). A process that
    #: runs many sessions loads the bank once, but even so the whole reproduction ran
    #: 2.7 % longer with it (docs/performance.md): lockstep steps the scalar drives
    compiled_drives: bool | None = None


def default_log_path(cfg: Config, now: float | None = None) -> Path:
    """``runs/<timestamp>-<config>.mcap`` (in the configured folder)."""
    stamp = time.strftime("%Y%m%d-%H%M%S", time.localtime(now))
    return Path(cfg.log.dir) / f"{stamp}-{cfg.name}.mcap"


@contextlib.contextmanager
def _signals_to(session_interrupt: Callable[[], None]) -> Iterator[None]:
    """Turn SIGINT/SIGTERM into a safe stop at the next cycle boundary."""

    def handler(signum: int, frame: FrameType | None) -> None:
        session_interrupt()

    old = {}
    for sig in (signal.SIGINT, signal.SIGTERM):
        with contextlib.suppress(ValueError):  # not the main thread: leave signals alone
            old[sig] = signal.signal(sig, handler)
    try:
        yield
    finally:
        for sig, previous in old.items():
            signal.signal(sig, previous)


def _firmware_log(opts: RunOptions, tmpdir: Path) -> Path:
    """Where the virtual exoskeleton's output goes (a temporary file by default)."""
    return opts.firmware_log or tmpdir / "firmware.log"


@dataclass
class _Peer:
    """The spawned virtual exoskeleton: its process and the read end of its ready pipe."""

    proc: subprocess.Popen[bytes]
    ready_fd: int
    log_path: Path


def _busy_bus(bus: can.BusABC, codec: Codec, channel: str, heard: list[can.Message]) -> str | None:
    """Before a session starts drives of its own on a shared bus, listen for
    :data:`~exo_hil.runtime.monitor.LISTEN_S`: valid frames of the protocol there mean
    another session (its master, or its drives) is using the bus, and drives of ours
    answering with the same ids would break both sessions. Returns the reason to
    refuse the session for (exit 22, :class:`SecondMasterError`), before anything of
    ours is on the bus; None for a quiet bus. The valid frames heard are appended to
    ``heard`` (the log records them as another sender's)."""
    seen: dict[str, int] = {}
    deadline = time.monotonic() + LISTEN_S
    while True:
        left = deadline - time.monotonic()
        if left <= -LISTEN_S:  # a bus that never falls quiet: the window is long over
            break
        # past the window, what came in it and is still unread (this process held up)
        frame = bus.recv(min(left, 0.01) if left > 0 else 0.0)
        if frame is None:
            if left > 0:
                continue
            break
        try:
            codec.decode(frame)
        except FrameError:  # noise is not a session
            continue
        frame.is_rx = True
        heard.append(frame)
        name = f"{codec.message_name(frame.arbitration_id)} (id 0x{frame.arbitration_id:03X})"
        seen[name] = seen.get(name, 0) + 1
    if not seen:
        return None
    listed = ", ".join(f"{name} ×{count}" for name, count in seen.items())
    who = (
        f"another drive master on bus {channel!r}: frames the master did not send"
        if any(name.startswith("Sync ") for name in seen)
        else f"drives of another session on bus {channel!r}"
    )
    return (
        f"{who} ({listed}); pick another --channel, or --sim none to drive the drives "
        "that are there; refusing to start"
    )


def _spawn_firmware(cfg: Config, opts: RunOptions, tmpdir: Path) -> _Peer:
    """Start ``exo-hil firmware`` on the session's bus as a process of its own.

    It gets the write end of a pipe (``--ready-fd``) and writes :data:`READY_LINE`
    there once its drives are on the bus; see :func:`_await_ready`.
    """
    config_path = tmpdir / "firmware.toml"
    config_path.write_text(dump_toml(config_to_dict(cfg)), encoding="utf-8")
    cmd = [
        *opts.firmware_prefix,
        sys.executable,
        "-m",
        "exo_hil",
        "firmware",
        "--bus",
        cfg.bus.channel,
        "--interface",
        cfg.bus.interface,
        "--config",
        str(config_path),
        "--clock",
        cfg.timing.clock,
        "--seed",
        str(cfg.session.seed),
        *opts.firmware_args,
    ]
    out_path = _firmware_log(opts, tmpdir)
    read_end, write_end = os.pipe()
    cmd += ["--ready-fd", str(write_end)]
    out = open(out_path, "wb")  # noqa: SIM115 - handed to the child
    log.info("starting the virtual exoskeleton: %s", " ".join(cmd))
    try:
        proc = subprocess.Popen(
            cmd,
            stdin=subprocess.DEVNULL,
            stdout=out,
            stderr=subprocess.STDOUT,
            start_new_session=True,
            pass_fds=(write_end,),
        )
    except BaseException:
        os.close(read_end)
        raise
    finally:
        out.close()
        os.close(write_end)  # the child's copy is the only one: its exit is EOF here
    return _Peer(proc, read_end, out_path)


def _last_error(log_path: Path, *, errors_only: bool = False) -> str:
    """The last error line of the virtual exoskeleton's output (else its last line, or
    "" with ``errors_only``)."""
    try:
        lines = log_path.read_text(encoding="utf-8", errors="replace").splitlines()
    except OSError:
        lines = []
    lines = [line for line in lines if line.strip()]
    errors = [line for line in lines if "error" in line.lower()]
    if errors_only and not errors:
        return ""
    return (errors or lines or ["(no output)"])[-1].strip().removeprefix("exo-hil: error: ")


#: the virtual exoskeleton's warnings relayed into a session's output, at most
MAX_RELAYED = 20


def _relay_warnings(peer: _Peer, recorder: SessionRecorder | NullRecorder, t_ns: int) -> None:
    """The spawned virtual exoskeleton's warnings and errors so far (its account of a
    watchdog trip, of rejected frames, of physics running late) into this session's
    log (``/events``) and stderr: its own output is a temporary file, gone with it."""
    try:
        text = peer.log_path.read_text(encoding="utf-8", errors="replace")
    except OSError as err:
        log.warning("the virtual exoskeleton's output %s: %s", peer.log_path, err.strerror)
        return
    lines = [
        line.removeprefix("exo-hil: ")
        for line in text.splitlines()
        if line.startswith(("exo-hil: WARNING: ", "exo-hil: ERROR: ", "exo-hil: CRITICAL: "))
    ]
    if len(lines) > MAX_RELAYED:
        more = len(lines) - MAX_RELAYED
        lines = [*lines[: MAX_RELAYED - 1], f"... and {more + 1} more warnings (not shown)"]
    for line in lines:
        log.warning("virtual exoskeleton: %s", line)
        level = "warning" if line.startswith(("WARNING", "...")) else "error"
        recorder.event(t_ns, level, f"virtual exoskeleton: {line}")


def _how_it_ended(code: int) -> str:
    if code < 0:
        try:
            return f"was killed by {signal.Signals(-code).name}"
        except ValueError:
            return f"was killed by signal {-code}"
    return f"exited with code {code}"


def _await_ready(peer: _Peer, timeout_s: float) -> tuple[int, str] | None:
    """Wait for the spawned virtual exoskeleton to report that it is ready.

    Returns None once it has; else the session's exit code and why it cannot start:
    the child's own exit code and last error line if it ended first (2 if its config
    was refused, as this session's would be; else 5, the drives are dead), or 5 if it
    did not report ready within ``timeout_s``.
    """
    deadline = time.monotonic() + timeout_s
    late = (
        5,
        f"the virtual exoskeleton (exo-hil firmware, pid {peer.proc.pid}) did not "
        f"report ready within {timeout_s:g} s of its start",
    )
    seen = b""
    while True:
        left = deadline - time.monotonic()
        # past the deadline, one more look (held up, this process may not have read it)
        readable, _, _ = select.select([peer.ready_fd], [], [], min(max(left, 0.0), 0.5))
        if not readable:
            if left > 0:
                continue
            return late
        chunk = os.read(peer.ready_fd, 64)
        seen += chunk
        if READY_LINE in seen:
            return None
        if chunk and left <= 0:  # that look found no ready line
            return late
        if not chunk:  # EOF: the child closed its end, i.e. it has ended
            try:
                code = peer.proc.wait(5.0)
            except subprocess.TimeoutExpired:  # pragma: no cover - closed the pipe, alive
                code = 1
            why = _last_error(peer.log_path)
            exit_code = code if code == ConfigError.exit_code else 5
            return exit_code, (
                f"the virtual exoskeleton (exo-hil firmware) {_how_it_ended(code)} "
                f"before it was ready: {why}"
            )


def _stop_process(proc: subprocess.Popen[bytes], timeout_s: float = 5.0) -> None:
    if proc.poll() is not None:
        return
    proc.send_signal(signal.SIGTERM)
    try:
        proc.wait(timeout_s)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait(timeout_s)


def _peer_died(peer: _Peer, failed: bool) -> str | None:
    """Why the virtual exoskeleton ended during the session, or None if it still runs.

    A session that failed (a drive timeout, most often) gives a dying child a moment
    to be reaped: its death, not the silence it caused, is the cause to report.
    """
    code = peer.proc.poll()
    if code is None and failed:
        with contextlib.suppress(subprocess.TimeoutExpired):
            code = peer.proc.wait(1.0)
    if code is None:
        return None
    why = _last_error(peer.log_path, errors_only=True)
    return (
        f"the virtual exoskeleton (exo-hil firmware, pid {peer.proc.pid}) "
        f"{_how_it_ended(code)} during the session" + (f": {why}" if why else "")
    )


def realtime_scheduling(cfg: Config, role: str) -> contextlib.AbstractContextManager[object]:
    """For a realtime session, the OS's realtime help for this process (``timing``'s
    ``realtime_priority``, ``lock_memory``, ``cpu_affinity``; see
    :func:`~exo_hil.runtime.clock.realtime_os`); nothing in lockstep."""
    t = cfg.timing
    if t.clock != "realtime":
        return contextlib.nullcontext()
    return realtime_os(
        role, priority=t.realtime_priority, lock_memory=t.lock_memory, affinity=t.cpu_affinity
    )


def lockstep_cores(cfg: Config, peer: _Peer | None) -> contextlib.AbstractContextManager[object]:
    """For a lockstep session with ``timing.lockstep_cores`` ``shared`` or ``split``,
    the master's loop and the virtual exoskeleton it spawned pinned to one core or
    two (:func:`~exo_hil.runtime.clock.pin_lockstep`); else nothing."""
    t = cfg.timing
    if t.clock != "lockstep" or t.lockstep_cores == "any" or peer is None:
        return contextlib.nullcontext()
    return pin_lockstep(peer.proc.pid, t.lockstep_cores)


def _attach(
    recorder: SessionRecorder | NullRecorder,
    cfg: Config,
    files: dict[str, str],
    bus: dict[str, str],
) -> None:
    text = dump_toml(config_to_dict(cfg))
    recorder.add_metadata("exo_hil.config", {"name": cfg.name, "toml": text, **bus})
    recorder.add_attachment("config.toml", "application/toml", text.encode())
    for name, body in files.items():  # the profile's DBC (and EDS)
        recorder.add_attachment(name, "text/plain", body.encode())
    try:
        from exo_hil.runtime.exoskeleton_spec import exoskeleton_spec
        from firmware_sim.models import urdf_text

        urdf = urdf_text(exoskeleton_spec(cfg))
        recorder.add_attachment(f"exo{cfg.robot.n}.urdf", "application/xml", urdf.encode())
        recorder.robot_description(display_urdf(urdf))
    except (ImportError, ExoHilError) as err:  # the log stays usable without the model
        log.warning("robot model not attached to the log: %s", err)


def run_session(
    cfg: Config,
    opts: RunOptions,
    *,
    progress: Callable[[int, int], None] | None = None,
    on_finish: Callable[[Session], None] | None = None,
) -> SessionResult:
    """Run one session of ``cfg``; return its result (the exit code says why it ended).

    ``on_finish`` is called with the finished :class:`Session` before its resources
    are released (``exo-hil sweep`` reads the per-cycle arrays of ``session.log``)."""
    from exo_hil.can.bus import open_bus, resolve_interface

    # the drive profile (drives.profile) checks that the limits fit its frames and that
    # the schedule fits the bus: a schedule that the bus cannot carry fails in ways no
    # unit test shows, so it is refused
    profile = drive_profile(cfg)
    load = profile.check()
    controller = build_controller(cfg)
    # the drives this session starts itself get the key made on first use; real drives
    # (--sim none) need the key they were provisioned with. Only the exo protocol is
    # authenticated: the other profiles' drives have no key (docs/drives.md)
    key = installation_key(create=opts.sim != "none") if profile.name == "exo" else None
    with contextlib.ExitStack() as stack:
        tmpdir = Path(stack.enter_context(tempfile.TemporaryDirectory(prefix="exo-hil-")))
        service: Callable[[], object] | None = None
        peer: _Peer | None = None
        busy: str | None = None  #: why the bus is another session's (no drives spawned)
        heard: list[can.Message] = []  #: the other session's frames that said so
        if opts.sim == "inprocess":
            from exo_hil.runtime.exoskeleton_spec import exoskeleton_spec
            from exo_hil.runtime.loopback import loopback_pair
            from firmware_sim.profiles import virtual_exoskeleton

            bus_master, bus_drives = loopback_pair(cfg.bus.channel, fd=profile.is_fd)
            stack.callback(bus_drives.shutdown)
            stack.callback(bus_master.shutdown)
            exo = virtual_exoskeleton(
                bus_drives,
                exoskeleton_spec(cfg),
                codec=getattr(profile, "codec", None),  # exo's, loaded once
                key=key,
                clock="lockstep",
                seed=cfg.session.seed,
                compiled_drives=opts.compiled_drives,
            )
            stack.callback(exo.close)
            service = exo.poll
            bus: can.BusABC = bus_master
            interface = INPROCESS_INTERFACE
        else:
            interface = resolve_interface(cfg.bus.channel, cfg.bus.interface)
            bus = open_bus(cfg.bus.channel, cfg.bus.interface, fd=profile.is_fd)
            stack.callback(bus.shutdown)
            t = cfg.timing
            spin, cap = wait_spin(t.spin_us, t.lockstep_spin_max_us, t.clock)
            set_spin(bus, spin, adaptive_max_s=cap)
            if opts.sim == "process":
                exo_codec = getattr(profile, "codec", None)
                if isinstance(exo_codec, Codec):  # the exo profile: its frames are known
                    busy = _busy_bus(bus, exo_codec, cfg.bus.channel, heard)
                if busy is None:
                    peer = _spawn_firmware(cfg, opts, tmpdir)
                    stack.callback(_stop_process, peer.proc)
                    stack.callback(os.close, peer.ready_fd)
        used = bus_used(cfg, interface, opts.sim)
        recorder: SessionRecorder | NullRecorder
        if opts.log_path is not None or opts.live is not None:
            rec = SessionRecorder(
                opts.log_path,
                cfg.robot.joints,
                chunk_size=cfg.log.chunk_size,
                compression=cfg.log.compression,
                live=opts.live,
            )
            stack.callback(rec.close)
            recorder = rec
        else:
            recorder = NullRecorder()
        _attach(recorder, cfg, profile.attachments(), used)
        not_ready = _await_ready(peer, opts.ready_timeout_s) if peer is not None else None
        if busy is not None:
            not_ready = (SecondMasterError.exit_code, busy)
            for frame in heard:
                recorder.frame(frame, foreign=True)
        if not_ready is not None:
            # the drives cannot answer: their process never came up; say why, and do
            # not start the heartbeat wait against a bus with no drives on it
            result = SessionResult(exit_code=not_ready[0], reason=not_ready[1])
            result.joints = list(cfg.robot.joints)
            recorder.event(0, "error", f"session did not start: {result.reason}")
        else:
            master = profile.master(bus, listener=recorder, service=service, key=key)
            session = Session(
                cfg,
                master,
                controller,
                recorder,
                make_clock(cfg.timing.clock, cfg.timing.period_s),
                progress=progress,
            )
            if isinstance(recorder, SessionRecorder):
                recorder.use_clock(session.now_ns)
            with (
                _signals_to(session.interrupt),
                realtime_scheduling(cfg, "master"),
                lockstep_cores(cfg, peer),
            ):
                result = session.run()
            if on_finish is not None:
                on_finish(session)
            if peer is not None:
                _relay_warnings(peer, recorder, session.now_ns())
            died = _peer_died(peer, result.exit_code != 0) if peer is not None else None
            if died is not None and result.exit_code != 0:
                # "no status from drive(s) within 250 ms" because their process is gone
                result.reason = f"{died} (then: {result.reason})"
            recorder.event(
                session.now_ns(),
                "info" if result.exit_code == 0 else "error",
                f"session ended: {result.reason} (exit {result.exit_code})",
            )
        result.interface, result.channel = interface, cfg.bus.channel
        result.drives_simulated = opts.sim != "none"
        result.log_path = str(opts.log_path) if opts.log_path is not None else None
        result.bus_load = load.total
    if result.exit_code == 0 and result.run_cycles == 0:
        raise SessionError("the session ran no cycle")  # pragma: no cover - defensive
    return result


#: the interface named for ``--sim inprocess`` (python-can buses inside this process)
INPROCESS_INTERFACE = "in-process loopback"


def bus_used(cfg: Config, interface: str, sim: str) -> dict[str, str]:
    """What the log's metadata says of the bus: interface, channel, simulated drives."""
    drives = {
        "process": "simulated (exo-hil firmware, started by this session)",
        "inprocess": "simulated (in this process)",
        "none": "not started by this session (--sim none): whatever answers on the bus",
    }
    return {
        "interface": interface,
        "channel": cfg.bus.channel,
        "drives_simulated": "true" if sim != "none" else "false",
        "drives": drives.get(sim, sim),
    }
