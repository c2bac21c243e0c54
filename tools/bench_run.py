"""Benchmark of whole HIL sessions (issue 16 targets), against a naive loop in the same run.

    python tools/bench_run.py [--duration 20] [--realtime-s 60] [--skip-realtime]
                              [--realtime-sessions mfacc,asmc,arm8] [--realtime-variants default]
                              [--no-relay-baseline] [--no-breakdown]

Rows:

- ``cross-process``: the default session (``exo-hil run``: 5-DOF Example 3, lockstep,
  MCAP logging) with the virtual exoskeleton in its own process on ``exovcan``.
  Target: ≥ 5× faster than real time (≤ 200 µs a cycle).
- ``cross-process relay``: the same with every frame through the ``exovcan`` broker
  (``vbus.configure(relay=True)``: the transport before the shared-memory ring, two
  hand-overs a direction), the baseline of the row above.
- ``in-process``: the same with the exoskeleton in this process on the loopback bus.
- ``in-process, bank``: the same with the drives as the compiled bank
  (:mod:`firmware_sim.bank`, what realtime steps), its kernel loaded before the run:
  the difference per cycle.
  Target: ≥ 10× faster than real time (≤ 100 µs a cycle) and ≥ 5× the naive row.
- ``naive in-process``: the same session assembled from naive parts: cantools strict
  encode/decode for every frame (the codec's reference path), python-can's
  ``virtual`` bus (the log is the session recorder's, foxglove-sdk's writer: there is one).
- ``realtime``: ``--clock realtime`` cross-process for ``--realtime-s`` seconds, each
  of ``--realtime-sessions``: the default session (``mfacc``), the same under ASMC
  (``asmc``) and the 8-joint CAN FD config (``arm8``), every ``timing`` help of the OS
  on; with ``--realtime-variants`` also, against it, the plain loop (no spin, no
  SCHED_FIFO, no mlockall, no affinity) and the plain loop plus each one of them.
  Targets: cycle-start jitter p99 ≤ 200 µs, overruns ≤ 0.1 %. Under each row, its
  log's three longest cycles and the controller's step in each: a long cycle whose
  step is short was lost outside the control law (the host, the bus, the drives),
  one whose step is most of it in the law (an 8-joint session's first envelope QP
  once took 17-19 ms of a 19 ms cycle: the first matrix product under ``mlockall``).
- ``floor``: the machine's own realtime floor, before and after the realtime
  sessions: a trivial 1 kHz loop with 120 µs of work on the realtime clock's
  sleep-then-spin schedule, plain and with SCHED_FIFO and one core, and two such
  loops at once in two processes (``two loops``: both vCPUs busy, as a session's
  master and drives keep them; on this VM the steal time of a whole session has been
  ten times that of the one-loop floor measured a minute before). Realtime figures
  are comparable only next to it (a VM on a shared host loses the CPU for
  milliseconds at a time).

Every row also prints the host's steal time while it ran (``/proc/stat``: the share
of the vCPUs' time the hypervisor gave to other guests): on this shared VM the same
session takes 150-190 µs a cycle in a quiet minute and 250-450 µs in a busy one, so a
figure means little without it. ``--rounds`` runs the cross-process session that
many times in a row (median, best, worst).

The realtime factor is over the trajectory phase (simulated time / wall time of the
run phase); the total wall time of the command, including start-up, is shown too.

``CPU per cycle`` splits the cross-process session's processor time between the three
processes (master, virtual exoskeleton, ``exovcan`` broker). It is the marginal cost:
the CPU of the full session minus that of a short one, over the cycles between them,
so start-up (imports, PyBullet, the DBC) cancels out. Lockstep processes can at best
run side by side, so the sum over the machine's cores is a floor on the wall time of
a cycle, whatever the scheduling.

The same rows for the session with no spin (``timing.spin_us = 0``: every wait sleeps
at once on the wake-up FIFO) separate the work from the waiting: a spinning process
burns its wait as CPU (``--no-sleep-cpu`` skips them).

``breakdown`` times the parts of a cycle in an instrumented in-process session (each
part's own time, nested parts subtracted): codec (encode and decode), transport
(the bus's send and receive), master (the protocol: counters, E2E, bookkeeping),
drives (the firmware's emulation), plant (PyBullet and the patient), controller
(``update`` and ``info``), log (the recorder), session (the rest of the loop). The
same for the master's side of a cross-process session, where ``transport`` includes
the wait for the drives' answer. The instrumentation's own cost shows as the
difference to the uninstrumented row.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import can

from exo_hil.can.codec import Codec
from exo_hil.config import load_config
from exo_hil.config.schema import Config
from exo_hil.errors import SessionInterrupted
from exo_hil.profiles.exo_master import DriveMaster
from exo_hil.runtime.clock import RealtimeClock, make_clock, realtime_os
from exo_hil.runtime.controllers import build_controller
from exo_hil.runtime.exoskeleton_spec import exoskeleton_spec
from exo_hil.runtime.recorder import SessionRecorder
from exo_hil.runtime.runner import RunOptions, run_session
from exo_hil.runtime.session import Session, SessionResult
from firmware_sim.bank import DriveBank
from firmware_sim.settings import DriveSettings


def naive_session(cfg: Config, log: Path) -> SessionResult:
    """The default session from naive parts (see the module docstring)."""
    from firmware_sim.exoskeleton import VirtualExoskeleton

    codec = Codec.load(cfg.bus.dbc, fast=False)
    channel = f"bench-{os.getpid()}"
    bus_master = can.Bus(interface="virtual", channel=channel, protocol=can.CanProtocol.CAN_FD)
    bus_drives = can.Bus(interface="virtual", channel=channel, protocol=can.CanProtocol.CAN_FD)
    exo = VirtualExoskeleton(
        bus_drives, codec, exoskeleton_spec(cfg), clock="lockstep", seed=cfg.session.seed
    )
    recorder = SessionRecorder(log, cfg.robot.joints)
    master = DriveMaster(bus_master, codec, cfg.robot.node_ids, listener=recorder, service=exo.poll)
    session = Session(
        cfg, master, build_controller(cfg), recorder, make_clock("lockstep", cfg.timing.period_s)
    )
    recorder.use_clock(session.now_ns)
    try:
        return session.run()
    finally:
        recorder.close()
        exo.close()
        bus_master.shutdown()
        bus_drives.shutdown()


def _cpu_s(pid: int | None) -> float:
    """User + system CPU of a live process [s] (0 if it is gone)."""
    if pid is None or pid < 0:
        return 0.0
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except OSError:
        return 0.0
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def _cross_process_cpu(
    cfg: Config, log: Path, *, relay: bool = False
) -> tuple[SessionResult, float, dict[str, float]]:
    """Run the cross-process session; return it, its wall time and the CPU per process.
    With ``relay`` every frame goes through the broker (the transport before the ring)."""
    from exo_hil.can import vbus

    # a client of our own keeps the broker alive, so its CPU can be read before and after
    keep = can.Bus(interface="exovcan", channel="bench-keepalive")
    try:
        vbus.configure(cfg.bus.channel, relay=relay)
        broker = vbus.broker_pid()
        before = (
            resource.getrusage(resource.RUSAGE_SELF),
            resource.getrusage(resource.RUSAGE_CHILDREN),
            _cpu_s(broker),
        )
        t0 = time.perf_counter()
        res = _session(cfg, RunOptions(log_path=log, sim="process"))
        wall = time.perf_counter() - t0
        after = (
            resource.getrusage(resource.RUSAGE_SELF),
            resource.getrusage(resource.RUSAGE_CHILDREN),
            _cpu_s(broker),
        )
    finally:
        keep.shutdown()

    def used(i: int) -> float:
        a, b = after[i], before[i]
        assert isinstance(a, resource.struct_rusage) and isinstance(b, resource.struct_rusage)
        return (a.ru_utime + a.ru_stime) - (b.ru_utime + b.ru_stime)

    after_b, before_b = after[2], before[2]
    assert isinstance(after_b, float) and isinstance(before_b, float)
    cpu = {"master": used(0), "exoskeleton": used(1), "broker": after_b - before_b}
    return res, wall, cpu


def _cpu_rows(
    short: tuple[SessionResult, dict[str, float]],
    full: tuple[SessionResult, dict[str, float]],
    period_s: float,
) -> list[str]:
    """The marginal CPU per cycle of each process, and the wall-time floor it sets."""
    (r0, c0), (r1, c1) = short, full
    cycles = r1.cycles - r0.cycles
    if cycles <= 0:
        return []
    per = {k: (c1[k] - c0[k]) / cycles * 1e6 for k in c1}
    total = sum(per.values())
    cores = os.cpu_count() or 1
    floor = total / cores
    lines = [
        "cross-process CPU per cycle (marginal, start-up excluded): "
        + ", ".join(f"{k} {v:.0f} µs" for k, v in per.items())
        + f"; total {total:.0f} µs",
        f"  floor on {cores} cores: {floor:.0f} µs per cycle = at most"
        f" {period_s * 1e6 / floor if floor else 0.0:.1f}× real time with perfect overlap"
        f" (5× needs ≤ {period_s * 1e6 / 5:.0f} µs per cycle)",
    ]
    return lines


def _marginal_line(
    short_cfg: Config,
    full: tuple[SessionResult, dict[str, float]],
    log: Path,
    label: str,
    *,
    relay: bool = False,
) -> list[str]:
    """The marginal CPU row of a variant's ``full`` session against a short one of
    ``short_cfg`` run now, labelled ``label`` (its floor line left out)."""
    short, _, short_cpu = _cross_process_cpu(short_cfg, log, relay=relay)
    lines = _cpu_rows((short, short_cpu), full, short_cfg.timing.period_s)
    return [line.replace("cross-process CPU", label) for line in lines[:1]]


class Breakdown:
    """Exclusive wall time per part of the cycle, by wrapping the parts' methods."""

    def __init__(self) -> None:
        self.seconds: dict[str, float] = {}
        self._stack: list[float] = []  # time spent in wrapped callees, per open call
        self._undo: list[tuple[object, str, object]] = []

    def wrap(self, owner: object, name: str, part: str) -> None:
        """Time ``owner.name`` (a class's method or an instance's attribute) as ``part``."""
        original = getattr(owner, name, None)
        if original is None:
            return
        clock, stack, seconds = time.perf_counter, self._stack, self.seconds
        seconds.setdefault(part, 0.0)

        def timed(*args: object, **kwargs: object) -> object:
            stack.append(0.0)
            t0 = clock()
            try:
                return original(*args, **kwargs)
            finally:
                spent = clock() - t0
                inner = stack.pop()
                seconds[part] += spent - inner
                if stack:
                    stack[-1] += spent

        self._undo.append(
            (owner, name, owner.__dict__.get(name) if hasattr(owner, "__dict__") else None)
        )
        setattr(owner, name, timed)

    def window(self, owner: object, name: str) -> None:
        """Keep what the parts spend inside ``owner.name`` (the run phase), and its wall
        time, as :attr:`run` and :attr:`run_wall_s`."""
        original = getattr(owner, name)
        self.run: dict[str, float] = {}
        self.run_wall_s = 0.0

        def windowed(*args: object, **kwargs: object) -> object:
            before = dict(self.seconds)
            t0 = time.perf_counter()
            try:
                return original(*args, **kwargs)
            finally:
                self.run_wall_s = time.perf_counter() - t0
                self.run = {k: v - before.get(k, 0.0) for k, v in self.seconds.items()}

        self._undo.append((owner, name, vars(owner).get(name)))
        setattr(owner, name, windowed)

    def restore(self) -> None:
        for owner, name, before in reversed(self._undo):
            if before is None:
                delattr(owner, name)
            else:
                setattr(owner, name, before)
        self._undo.clear()


def _instrumented(cfg: Config, log: Path, sim: str) -> tuple[SessionResult, Breakdown]:
    """Run the session with its parts timed (see the module docstring)."""
    import exo_hil.runtime.runner as runner
    from exo_hil.can.vbus.client import ExoVirtualBus
    from exo_hil.runtime.loopback import LoopbackBus
    from exo_hil.runtime.monitor import BusWatch, EchoCheck, ReportCheck
    from exo_hil.runtime.recorder import NullRecorder
    from firmware_sim.drive import Drive
    from firmware_sim.exoskeleton import VirtualExoskeleton
    from firmware_sim.patient import Patient
    from firmware_sim.plant import Plant

    bd = Breakdown()
    for name in ("encode", "decode"):
        bd.wrap(Codec, name, "codec")
    for bus_cls in (LoopbackBus, ExoVirtualBus):
        for name in ("send", "send_batch", "recv", "recv_batch"):
            bd.wrap(bus_cls, name, "transport")
    for name in ("_handle", "poll", "send_sync", "send_torques", "collect_statuses"):
        bd.wrap(DriveMaster, name, "master")
    for name in ("poll", "_handle", "_on_sync", "_flush"):
        bd.wrap(VirtualExoskeleton, name, "drives")
    for name in ("on_sync", "commit", "end_interval", "tick", "on_frame"):
        bd.wrap(Drive, name, "drives")
    bd.wrap(Plant, "step", "plant")
    bd.wrap(Patient, "torques", "plant")
    for rec_cls in (SessionRecorder, NullRecorder):
        for name in (
            "on_message_received",
            "frame",
            "joint_state",
            "controller",
            "drives",
            "drive_states",
            "timing",
            "event",
        ):
            bd.wrap(rec_cls, name, "log")
    for check_cls in (BusWatch, ReportCheck, EchoCheck):
        bd.wrap(check_cls, "check", "monitor")
    bd.window(Session, "_run_trajectory")
    build = getattr(runner, "build_controller")  # noqa: B009 - patched below, put back after

    def timed_controller(c: Config) -> Any:
        controller = build(c)
        bd.wrap(controller, "update", "controller")
        bd.wrap(controller, "info", "controller")
        return controller

    setattr(runner, "build_controller", timed_controller)  # noqa: B010
    try:
        res = _session(cfg, RunOptions(log_path=log, sim=sim))
    finally:
        setattr(runner, "build_controller", build)  # noqa: B010
        bd.restore()
    return res, bd


def _breakdown_line(label: str, res: SessionResult, bd: Breakdown) -> str:
    """µs per run-phase cycle of each part; ``session`` is the rest of the loop."""
    cycles = max(res.run_cycles, 1)
    parts = ("codec", "transport", "master", "drives", "plant", "controller", "log", "monitor")
    per = {p: bd.run[p] / cycles * 1e6 for p in parts if bd.run.get(p)}
    per["session"] = bd.run_wall_s / cycles * 1e6 - sum(per.values())
    return (
        f"{label}: "
        + ", ".join(f"{p} {v:.0f}" for p, v in per.items())
        + f"; cycle {bd.run_wall_s / cycles * 1e6:.0f} µs"
    )


def host_ticks() -> tuple[int, int]:
    """(steal, total) CPU ticks of the whole machine since boot (``/proc/stat``; zeros
    where there is none): the time the hypervisor gave this VM's vCPUs to others."""
    try:
        with open("/proc/stat") as f:
            fields = [int(x) for x in f.readline().split()[1:9]]
    except (OSError, ValueError):
        return 0, 0
    return (fields[7] if len(fields) > 7 else 0), sum(fields)


def steal_since(before: tuple[int, int]) -> str:
    """The share of the machine's CPU time stolen by the host since ``before``."""
    steal, total = host_ticks()
    if total <= before[1]:
        return "steal n/a"
    return f"steal {(steal - before[0]) / (total - before[1]) * 100:.1f} %"


def _row(name: str, res: SessionResult, wall: float, target: str) -> str:
    rf = res.sim_s / wall if wall else 0.0
    period_s = res.sim_s / res.cycles if res.cycles else 0.0
    run_rf = (res.run_cycles * period_s) / res.run_wall_s if res.run_wall_s else 0.0
    per_cycle = res.run_wall_s / res.run_cycles * 1e6 if res.run_cycles else 0.0
    return (
        f"{name:<20} {res.reason[:22]:<22} {wall:>8.2f} {per_cycle:>10.0f} {run_rf:>8.1f}x"
        f" {rf:>8.1f}x  {target}"
    )


#: the lockstep hand-over variants: name -> the ``timing`` keys it sets
HANDOVER_VARIANTS: dict[str, dict[str, Any]] = {
    "fixed spin": {"lockstep_spin_max_us": 0.0, "lockstep_cores": "any"},
    "adaptive spin": {"lockstep_spin_max_us": 2000.0, "lockstep_cores": "any"},
    "shared core": {"lockstep_spin_max_us": 0.0, "lockstep_cores": "shared"},
    "shared+adaptive": {"lockstep_spin_max_us": 2000.0, "lockstep_cores": "shared"},
    "split cores": {"lockstep_spin_max_us": 0.0, "lockstep_cores": "split"},
    "split+adaptive": {"lockstep_spin_max_us": 2000.0, "lockstep_cores": "split"},
}


@contextlib.contextmanager
def cpu_hog(on: bool) -> Iterator[None]:
    """With ``on``, a busy loop in a process of its own while the block runs (another
    engineer's test suite, in miniature)."""
    if not on:
        yield
        return
    hog = subprocess.Popen([sys.executable, "-c", "while 1: pass"])
    try:
        yield
    finally:
        hog.kill()
        hog.wait()


def handover_rows(cfg: Config, tmp: Path, names: list[str], hog: bool) -> None:
    """The cross-process session under each lockstep hand-over variant, alternated."""
    label = " + CPU hog" if hog else ""
    for name in names:
        keys = {f"timing.{k}": v for k, v in HANDOVER_VARIANTS[name].items()}
        v_cfg = load_config(None, overrides={"timing.duration_s": cfg.timing.duration_s, **keys})
        with cpu_hog(hog):
            res, wall, cpu = _cross_process_cpu(v_cfg, tmp / "handover.mcap")
        total = sum(cpu.values()) / max(res.cycles, 1) * 1e6
        print(
            _row(f"x {name}{label}"[:20], res, wall, f"CPU {total:.0f} µs/cycle (with start-up)"),
            flush=True,
        )


#: the realtime variants: name -> the ``timing`` keys it sets (the rest as the default)
PLAIN = {"spin_us": 0.0, "realtime_priority": 0, "lock_memory": False, "cpu_affinity": False}
REALTIME_VARIANTS: dict[str, dict[str, Any]] = {
    "default": {},
    "plain": PLAIN,
    "plain+spin": {**PLAIN, "spin_us": 300.0},
    "plain+affinity": {**PLAIN, "cpu_affinity": True},
    "plain+mlockall": {**PLAIN, "lock_memory": True},
    "plain+fifo": {**PLAIN, "realtime_priority": 10},
    "spin+affinity": {**PLAIN, "spin_us": 300.0, "cpu_affinity": True},
}


#: the realtime sessions issue 16 asks for: name -> (config, overrides)
REALTIME_SESSIONS: dict[str, tuple[str | None, dict[str, Any]]] = {
    "mfacc": (None, {}),  # the default session (example3: 5 joints, FFDL-MFACC)
    "asmc": (None, {"controller.name": "asmc"}),
    "arm8": ("arm8", {}),  # 8 joints, CAN FD
}


def floor_loop(seconds: float, work_s: float = 120e-6, *, realtime: bool = False) -> str:
    """The machine's realtime floor: a 1 kHz loop doing ``work_s`` of spinning on the
    realtime clock's schedule; with ``realtime``, under SCHED_FIFO on one core."""
    ctx = realtime_os(
        "master", priority=10 if realtime else 0, lock_memory=realtime, affinity=realtime
    )
    ticks = host_ticks()
    with ctx:
        clock = RealtimeClock(1e-3)
        cycles = round(seconds * 1000)
        clock.start()
        for k in range(cycles):
            clock.wait_cycle(k)
            t = time.perf_counter()
            while time.perf_counter() - t < work_s:
                pass
    st = clock.stats
    return (
        f"p50 {st.percentile(50) * 1e6:.0f} µs, p99 {st.percentile(99) * 1e6:.0f} µs,"
        f" overruns {st.overruns} of {cycles} = {st.overruns / cycles * 100:.3f} %;"
        f" {steal_since(ticks)}"
    )


def _floor_child(seconds: float, ready: Any, out: Any) -> None:
    ready.set()
    out.put(floor_loop(seconds))


def floor_two_loops(seconds: float, child: Any = _floor_child) -> str:
    """The floor with both vCPUs loaded as a session loads them: the trivial loop in
    this process and a second one in another at once (a session's master and drives;
    the hypervisor takes more from a guest that keeps both vCPUs busy). Both rows."""
    import multiprocessing
    import queue

    ctx = multiprocessing.get_context("spawn")
    out, ready = ctx.Queue(), ctx.Event()
    other = ctx.Process(target=child, args=(seconds, ready, out), daemon=True)
    other.start()
    try:
        if not ready.wait(60.0):
            return "not measured: the second loop's process did not start within 60 s"
        mine = floor_loop(seconds)
        deadline = time.monotonic() + seconds + 30.0
        while True:
            try:
                theirs = out.get(timeout=0.5)
                break
            except queue.Empty:
                if not other.is_alive() or time.monotonic() > deadline:
                    return f"{mine}; the second loop gave no row (exit code {other.exitcode})"
    finally:
        other.join(5.0)
        if other.is_alive():
            other.kill()
    return f"{mine}\n  the second loop at once:    {theirs}"


def realtime_row(name: str, res: SessionResult, wall: float) -> str:
    cycles = max(res.cycles, 1)
    return (
        f"realtime {name:<15} {res.reason[:20]:<20} jitter p50 {res.jitter_p50_s * 1e6:>5.0f} µs,"
        f" p99 {res.jitter_p99_s * 1e6:>6.0f} µs; overruns {res.overruns:>5} of {cycles}"
        f" = {res.overruns / cycles * 100:6.3f} %; wall {wall:.1f} s; master on the"
        f" processor {res.cpu_share:.0%} (at most {res.cpu_share_peak:.0%} in a second"
        + (f", spins held under {res.duty_limit:.0%})" if res.duty_limit else ")")
    )


def longest_cycles(log_path: Path, count: int = 3) -> str:
    """The ``count`` longest cycles of a session log (``/timing``) with the controller's
    step in each (``/controller``'s solve time, same cycle) and where the cycle's time
    went (``/timing``'s parts: statuses read, control, slot wait, log; in realtime the
    processor time too: a long cycle with little of it was held off the processor),
    longest first."""
    from exo_hil.log import controller as controller_channel
    from exo_hil.log import timing as timing_channel
    from exo_hil.log.file import read_log

    log = read_log(log_path, topics=("/timing", "/controller"))
    ts = timing_channel.read(log)
    if not len(ts.cycle):
        return "no /timing messages"
    order = sorted(range(len(ts.cycle)), key=lambda i: -float(ts.cycle_time_s[i]))[:count]
    wanted = {int(ts.cycle[i]) for i in order}
    steps: dict[int, float] = {}
    for t_ns, data in log.raw("/controller"):
        rec = controller_channel.record(t_ns, data)
        if rec.cycle in wanted:
            steps[rec.cycle] = rec.solve_time_s
    t0 = int(ts.t_ns[0])
    parts = []
    for i in order:
        k = int(ts.cycle[i])
        step = f"{steps[k] * 1e3:.2f} ms" if k in steps else "none logged"
        where = ", ".join(
            f"{name} {getattr(ts, f'{name}_s')[i] * 1e3:.2f}" for name in timing_channel.PARTS
        )
        if ts.cpu_s[i] > 0.0:  # realtime: how much of it the process was on a processor
            where += f" ms; on the processor {ts.cpu_s[i] * 1e3:.2f}"
        parts.append(
            f"{ts.cycle_time_s[i] * 1e3:.1f} ms at {(int(ts.t_ns[i]) - t0) / 1e9:.2f} s "
            f"({ts.phase[i]}; controller step {step}; {where} ms)"
        )
    return "longest cycles: " + ", ".join(parts)


def _names(
    parser: argparse.ArgumentParser, text: str, known: dict[str, Any], what: str
) -> list[str]:
    """The comma-separated names of ``text`` (a usage error names any unknown one)."""
    names = [v for v in text.split(",") if v]
    unknown = [v for v in names if v not in known]
    if unknown:
        parser.error(f"unknown {what}(s) {unknown}: expected some of " + ", ".join(known))
    return names


def _session(cfg: Config, opts: RunOptions) -> SessionResult:
    """:func:`run_session`; the benchmark stops where its user stopped the session (Ctrl-C
    or SIGTERM: the session safe-stops and ends with 130, which is no figure)."""
    res = run_session(cfg, opts)
    if res.exit_code == SessionInterrupted.exit_code:
        raise KeyboardInterrupt
    return res


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--duration", type=float, default=20.0)
    parser.add_argument(
        "--rounds",
        type=int,
        default=3,
        help="cross-process sessions in a row (median, best, worst; each with the host's"
        " steal time)",
    )
    parser.add_argument("--realtime-s", type=float, default=60.0)
    parser.add_argument("--skip-realtime", action="store_true")
    parser.add_argument(
        "--no-relay-baseline", action="store_true", help="skip the cross-process relay row"
    )
    parser.add_argument("--no-breakdown", action="store_true", help="skip the breakdown")
    parser.add_argument(
        "--no-sleep-cpu",
        action="store_true",
        help="skip the cross-process CPU rows with no spin (the waits sleep at once)",
    )
    parser.add_argument(
        "--realtime-variants",
        default="default",
        help="comma-separated realtime variants to run on each realtime session (default:"
        " default; any of " + ", ".join(REALTIME_VARIANTS) + ")",
    )
    parser.add_argument(
        "--realtime-sessions",
        default=",".join(REALTIME_SESSIONS),
        help="comma-separated realtime sessions (default: all of "
        + ", ".join(REALTIME_SESSIONS)
        + ")",
    )
    parser.add_argument(
        "--skip-lockstep", action="store_true", help="only the floor and the realtime rows"
    )
    parser.add_argument(
        "--handover-variants",
        default=",".join(HANDOVER_VARIANTS),
        help="comma-separated lockstep hand-over variants to run cross-process (default: all"
        " of " + ", ".join(HANDOVER_VARIANTS) + "; '' for none)",
    )
    parser.add_argument(
        "--handover-rounds", type=int, default=1, help="alternations of the hand-over variants"
    )
    parser.add_argument(
        "--hog", action="store_true", help="the hand-over variants once more beside a CPU hog"
    )
    args = parser.parse_args()
    tmp = Path(tempfile.mkdtemp(prefix="bench-run-"))
    os.environ.setdefault("EXOHIL_VBUS_DIR", str(Path("/tmp") / f"exobench-{os.getpid()}"))
    cfg = load_config(None, overrides={"timing.duration_s": args.duration})
    if not args.skip_lockstep:
        print(
            f"{args.duration:g} s sessions of {cfg.name} ({cfg.robot.n} joints), lockstep, logged"
        )
        header = (
            f"{'variant':<20} {'result':<22} {'wall s':>8} {'µs/cycle':>10} {'run RTF':>9}"
            f" {'all RTF':>9}  target"
        )
        print(header)
        print("-" * len(header))
        rows: list[tuple[str, SessionResult, float]] = []
        rounds: list[tuple[float, SessionResult, float, dict[str, float]]] = []
        for k in range(max(1, args.rounds)):
            ticks = host_ticks()
            res, wall, cpu = _cross_process_cpu(cfg, tmp / f"process-{k}.mcap")
            label = "cross-process" if args.rounds <= 1 else f"cross-process #{k + 1}"
            target = f"≥ 5× real time (≤ 200 µs a cycle); {steal_since(ticks)}"
            print(_row(label, res, wall, target), flush=True)
            per_cycle = res.run_wall_s / max(res.run_cycles, 1) * 1e6
            rounds.append((per_cycle, res, wall, cpu))
        if len(rounds) > 1:
            times = sorted(r[0] for r in rounds)
            print(
                f"cross-process over {len(rounds)} rounds: median {statistics.median(times):.0f},"
                f" best {times[0]:.0f}, worst {times[-1]:.0f} µs a cycle"
            )
        # the median round stands for the session in the CPU rows below
        _, res, wall, cpu = sorted(rounds, key=lambda r: r[0])[(len(rounds) - 1) // 2]
        rows.append(("cross-process", res, wall))
        relay_cpu: tuple[SessionResult, dict[str, float]] | None = None
        if not args.no_relay_baseline:
            relay, wall_r, cpu_r = _cross_process_cpu(cfg, tmp / "relay.mcap", relay=True)
            print(_row("cross-process relay", relay, wall_r, "baseline (broker path)"), flush=True)
            relay_cpu = (relay, cpu_r)
            if relay.run_wall_s and res.run_wall_s:
                ratio = relay.run_wall_s / relay.run_cycles / (res.run_wall_s / res.run_cycles)
                print(f"cross-process ring vs relay: {ratio:.2f}× faster per cycle")
        t0, ticks = time.perf_counter(), host_ticks()
        res = _session(cfg, RunOptions(log_path=tmp / "inprocess.mcap", sim="inprocess"))
        wall = time.perf_counter() - t0
        target = f"≥ 10× real time (≤ 100 µs a cycle); {steal_since(ticks)}"
        print(_row("in-process", res, wall, target), flush=True)
        rows.append(("in-process", res, wall))
        # the same session with the drives as the compiled bank (what realtime steps, and
        # a reproduction's workers): per cycle, its kernel loaded before the clock starts
        DriveBank([1], [DriveSettings()], period_s=cfg.timing.period_s)  # load it: not timed
        t0, ticks = time.perf_counter(), host_ticks()
        banked = _session(
            cfg,
            RunOptions(log_path=tmp / "inprocess-bank.mcap", sim="inprocess", compiled_drives=True),
        )
        wall_b = time.perf_counter() - t0
        print(_row("in-process, bank", banked, wall_b, steal_since(ticks)), flush=True)
        if res.run_cycles and banked.run_cycles:
            per = res.run_wall_s / res.run_cycles
            per_b = banked.run_wall_s / banked.run_cycles
            print(
                f"in-process, drives as the compiled bank: {(per - per_b) * 1e6:+.1f} µs a cycle "
                f"(the scalar drives' cycle is {per / per_b:.3f}× the bank's)"
            )
        short_cfg = load_config(None, overrides={"timing.duration_s": min(2.0, args.duration / 4)})
        short, _, short_cpu = _cross_process_cpu(short_cfg, tmp / "process-short.mcap")
        cpu_lines = _cpu_rows((short, short_cpu), (rows[0][1], cpu), cfg.timing.period_s)
        if relay_cpu is not None:
            cpu_lines += _marginal_line(
                short_cfg, relay_cpu, tmp / "relay-short.mcap", "relay baseline CPU", relay=True
            )
        if not args.no_sleep_cpu:
            # the same pair of sessions with no spin (every wait sleeps at once): the CPU
            # the processes need for their work, without what their waits burn
            s_cfg, s_short_cfg = (
                load_config(
                    None,
                    overrides={
                        "timing.duration_s": d,
                        "timing.spin_us": 0.0,
                        "timing.lockstep_spin_max_us": 0.0,
                    },
                )
                for d in (args.duration, short_cfg.timing.duration_s)
            )
            s_full, s_wall, s_cpu = _cross_process_cpu(s_cfg, tmp / "sleep.mcap")
            print(_row("cross-process, no spin", s_full, s_wall, "the waits sleep"), flush=True)
            cpu_lines += _marginal_line(
                s_short_cfg, (s_full, s_cpu), tmp / "sleep-short.mcap", "the same, no spin: CPU"
            )
        t0, ticks = time.perf_counter(), host_ticks()
        naive = naive_session(cfg, tmp / "naive.mcap")
        wall = time.perf_counter() - t0
        print(_row("naive in-process", naive, wall, f"baseline; {steal_since(ticks)}"), flush=True)
        inproc = rows[1][1]
        if naive.run_wall_s and inproc.run_wall_s:
            print(
                f"in-process vs naive: {naive.run_wall_s / inproc.run_wall_s:.2f}× faster per cycle"
            )
        for line in cpu_lines:
            print(line)
        handovers = _names(parser, args.handover_variants, HANDOVER_VARIANTS, "hand-over variant")
        for _ in range(args.handover_rounds if handovers else 0):
            handover_rows(cfg, tmp, handovers, hog=False)
            if args.hog:
                handover_rows(cfg, tmp, handovers, hog=True)
        if not args.no_breakdown:
            res_i, bd = _instrumented(cfg, tmp / "breakdown-in.mcap", "inprocess")
            print(_breakdown_line("breakdown in-process (instrumented)", res_i, bd), flush=True)
            res_x, bdx = _instrumented(cfg, tmp / "breakdown-x.mcap", "process")
            print(_breakdown_line("breakdown cross-process master", res_x, bdx), flush=True)
    if not args.skip_realtime:
        variants = _names(parser, args.realtime_variants, REALTIME_VARIANTS, "realtime variant")
        sessions = _names(parser, args.realtime_sessions, REALTIME_SESSIONS, "realtime session")
        floor_s = min(10.0, args.realtime_s)
        print(f"floor before, plain:         {floor_loop(floor_s)}", flush=True)
        print(f"floor before, FIFO one core: {floor_loop(floor_s, realtime=True)}", flush=True)
        print(f"floor before, two loops:     {floor_two_loops(floor_s)}", flush=True)
        for session in sessions:
            config, overrides = REALTIME_SESSIONS[session]
            for name in variants:
                keys = {f"timing.{k}": v for k, v in REALTIME_VARIANTS[name].items()}
                rt_cfg = load_config(
                    config,
                    overrides={
                        **overrides,
                        "timing.duration_s": args.realtime_s,
                        "timing.clock": "realtime",
                        **keys,
                    },
                )
                label = session if name == "default" else f"{session} {name}"
                t0, ticks = time.perf_counter(), host_ticks()
                rt_log = tmp / f"realtime-{session}-{name}.mcap"
                res = _session(rt_cfg, RunOptions(log_path=rt_log))
                row = realtime_row(label, res, time.perf_counter() - t0)
                print(f"{row}; {steal_since(ticks)}", flush=True)
                print(f"  {longest_cycles(rt_log)}", flush=True)
        print(f"floor after, plain:          {floor_loop(floor_s)}", flush=True)
        print(f"floor after, FIFO one core:  {floor_loop(floor_s, realtime=True)}", flush=True)
        print(f"floor after, two loops:      {floor_two_loops(floor_s)}", flush=True)
        print(
            "targets: jitter p99 ≤ 200 µs, overruns ≤ 0.1 % (or ≤ 1.5× / + 0.1 points of the floor)"
        )
    print(f"logs in {tmp}")
    return 0


if __name__ == "__main__":
    try:
        sys.exit(main())
    except KeyboardInterrupt:
        print(
            "bench_run: interrupted; no figures for the session that was stopped", file=sys.stderr
        )
        sys.exit(SessionInterrupted.exit_code)
