"""Session clocks: lockstep (as fast as the drives answer) and realtime (wall clock).

A clock decides when cycle ``k`` may start and measures how late it started. The
realtime clock sleeps until shortly before the cycle's scheduled start and spins the
rest of the way, which keeps cycle-start jitter in the tens of microseconds on an
idle core; a cycle that starts more than one period late is an *overrun* (its
schedule slot is lost; the clock does not try to catch up by bunching cycles).
"""

from __future__ import annotations

import contextlib
import ctypes
import errno
import os
import sys
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from exo_hil.can.vbus.spin import DUTY_MARGIN, DutyGuard, guard_duty, guarded, rt_share


@dataclass
class TimingStats:
    """Cycle-start lateness and overruns of a session."""

    overruns: int = 0
    jitter_s: list[float] = field(default_factory=list)

    def percentile(self, p: float) -> float:
        """The p-th percentile (0..100) of cycle-start jitter, in seconds."""
        if not self.jitter_s:
            return 0.0
        values = sorted(self.jitter_s)
        k = min(len(values) - 1, max(0, round(p / 100 * (len(values) - 1))))
        return values[k]


class Clock(Protocol):
    """When cycles start."""

    period_s: float
    stats: TimingStats
    skipped: int  #: periods lost to overruns so far: cycle k runs in period k + skipped
    #: the next cycle may start the moment this one's command is sent (no deadline to
    #: wait for), so the session sends the command and the next SYNC as one batch
    overlaps_sync: bool

    def start(self, first_cycle: int = 0) -> None: ...

    def wait_cycle(self, k: int) -> float:
        """Block until cycle ``k`` may start; return its lateness in seconds."""
        ...

    def slot(self, k: int) -> int:
        """The period in which cycle ``k`` runs (``k`` plus the periods lost to overruns)."""
        ...


class LockstepClock:
    """Cycles start as soon as the previous one is done (deterministic sessions)."""

    overlaps_sync = True  #: nothing to wait for: the next SYNC goes out with the command

    def __init__(self, period_s: float) -> None:
        self.period_s = period_s
        self.stats = TimingStats()
        self.skipped = 0  #: periods lost to overruns: none, in lockstep

    def start(self, first_cycle: int = 0) -> None:
        """Nothing to align to."""

    def wait_cycle(self, k: int) -> float:
        """Return at once: lockstep time is the cycle count."""
        return 0.0

    def slot(self, k: int) -> int:
        """Cycle ``k`` is period ``k``: none is ever lost."""
        return k


class RealtimeClock:
    """Cycles paced by the wall clock at ``period_s``."""

    overlaps_sync = False  #: the next SYNC waits for its deadline

    #: sleep until this long before the deadline, then spin
    spin_s = 300e-6

    def __init__(self, period_s: float) -> None:
        self.period_s = period_s
        self.stats = TimingStats()
        self._t0 = 0.0
        self.skipped = 0  #: periods lost to overruns so far (see :meth:`slot`)

    def start(self, first_cycle: int = 0) -> None:
        """Cycle ``first_cycle`` starts now (the cycles before it, and the periods they
        lost, are history: :meth:`slot` goes on from them)."""
        if first_cycle == 0:
            self.skipped = 0
        self._t0 = time.perf_counter() - (first_cycle + self.skipped) * self.period_s

    def wait_cycle(self, k: int) -> float:
        """Sleep/spin until cycle ``k``'s slot; count an overrun when it is already past."""
        target = self._t0 + (k + self.skipped) * self.period_s
        now = time.perf_counter()
        if now - target > self.period_s:
            # overrun: the previous cycle ate this slot; re-align to the next slot
            lost = int((now - target) / self.period_s)
            self.stats.overruns += 1
            self.skipped += lost
            target += lost * self.period_s
        remaining = target - now
        spin = guarded(self.spin_s)  # under SCHED_FIFO: within the kernel's realtime share
        if remaining > spin:
            time.sleep(remaining - spin)
        while True:
            now = time.perf_counter()
            if now >= target:
                break
        late = now - target
        self.stats.jitter_s.append(late)
        return late

    def slot(self, k: int) -> int:
        """The wall-clock period of cycle ``k``: after an overrun the lost periods count,
        so the log's time shows a stall of the master as the gap it was."""
        return k + self.skipped


def wait_spin(spin_us: float, lockstep_spin_max_us: float, clock: str) -> tuple[float, float]:
    """(spin, adaptive cap) in seconds of a session's waits for frames (``timing``'s
    ``spin_us`` and ``lockstep_spin_max_us``): the adaptive spin only in lockstep,
    where one side's wait is the other's turn (in realtime the drives wait for the
    next period's SYNC, and a spin through it would take their core)."""
    cap = lockstep_spin_max_us * 1e-6 if clock == "lockstep" else 0.0
    return spin_us * 1e-6, cap


def make_clock(kind: str, period_s: float) -> LockstepClock | RealtimeClock:
    """The clock named ``kind`` (``lockstep`` or ``realtime``)."""
    if kind == "realtime":
        return RealtimeClock(period_s)
    return LockstepClock(period_s)


# ---------------------------------------------------------------------- the OS side
#: mlockall(2) flags: the pages mapped now, and those mapped later
_MCL_CURRENT, _MCL_FUTURE = 1, 2
#: the roles of :func:`realtime_os`: which core each takes (first, last of the allowed)
ROLES = ("master", "drives")


def _stderr(line: str) -> None:
    sys.stderr.write(line + "\n")
    sys.stderr.flush()


def _why(err: OSError) -> str:
    name = errno.errorcode.get(err.errno or 0, str(err.errno))
    if err.errno == errno.EPERM:
        return f"not permitted ({name})"
    return f"failed ({name}: {err.strerror})"


def warm_numerics() -> None:
    """Make the numerical libraries allocate now what they allocate on first use.

    OpenBLAS (numpy's BLAS and LAPACK) maps a 32 MB work buffer on a thread's first
    level-3 call (a matrix product, a factorisation). Under ``mlockall(MCL_FUTURE)``
    that mapping is populated at once: the first product after the lock took 11-18 ms
    on this machine. In a session it came mid-run, in the cycle where the 8-joint
    config's envelope QP was first solved (``H = G P⁻¹ Gᵀ``): a 17-19 ms cycle, the
    drives ran on open-loop under the held torques, and the light joints faulted
    OVER_SPEED. One tiny product of each kind here, in the loop's thread before the
    lock, maps the buffer so that ``mlockall`` locks it with the rest
    (``tests/runtime/test_realtime_warmup.py`` watches ``VmLck``)."""
    a = np.ones((4, 3))
    spd = np.eye(3) * 2.0
    _ = a @ a.T  # dgemm, one operand transposed (the QP's G P⁻¹ Gᵀ)
    _ = a.T @ a
    _ = np.linalg.cholesky(spd)
    _ = np.linalg.solve(spd, np.ones(3))


def _libc_call(name: str, *args: int) -> None:
    libc = ctypes.CDLL(None, use_errno=True)
    if getattr(libc, name)(*args) != 0:
        code = ctypes.get_errno()
        raise OSError(code, os.strerror(code))


@contextlib.contextmanager
def realtime_os(
    role: str,
    *,
    priority: int,
    lock_memory: bool,
    affinity: bool,
    warn: Callable[[str], None] = _stderr,
) -> Iterator[list[str]]:
    """What realtime stacks ask of the OS, while the block runs: a SCHED_FIFO
    ``priority`` (0: none) and one core (``affinity``: the ``master`` on the first
    allowed core, the ``drives`` on the last) for the calling thread (the loop's;
    threads started before, such as a log writer's, keep the normal scheduler and
    every core), and locked memory (``mlockall``) for the process, the numerical
    libraries' lazy buffers mapped first (:func:`warm_numerics`). Yields what was
    applied; each step the OS refuses is one line to ``warn`` (stderr) and the rest
    goes on. Under SCHED_FIFO, where the kernel throttles realtime tasks
    (:func:`~exo_hil.can.vbus.spin.rt_share`), a :class:`~exo_hil.can.vbus.spin.DutyGuard`
    holds the thread under that share less :data:`~exo_hil.can.vbus.spin.DUTY_MARGIN`
    by shortening its spins (the clock's and the bus waits'). The previous policy,
    affinity, memory state and guard are restored at the end (a test process runs
    many sessions)."""
    if role not in ROLES:
        raise ValueError(f"realtime role must be one of {', '.join(ROLES)}, got {role!r}")
    if not 0 <= priority <= 99:
        raise ValueError(f"realtime priority must be 0..99 (0: off), got {priority!r}")
    applied: list[str] = []
    undo: list[Callable[[], None]] = []
    who = "exo-hil" if role == "master" else "exo-hil firmware"
    try:
        if affinity:
            allowed = sorted(os.sched_getaffinity(0))
            if len(allowed) < 2:
                warn(f"{who}: cpu affinity not applied: only CPU {allowed} allowed to this process")
            else:
                cpu = allowed[0] if role == "master" else allowed[-1]
                try:
                    os.sched_setaffinity(0, {cpu})
                except OSError as err:
                    warn(f"{who}: cpu affinity (CPU {cpu}) {_why(err)}: not pinned")
                else:
                    undo.append(lambda: os.sched_setaffinity(0, allowed))
                    applied.append(f"cpu {cpu}")
        if lock_memory:
            warm_numerics()
            try:
                _libc_call("mlockall", _MCL_CURRENT | _MCL_FUTURE)
            except OSError as err:
                why = "exceeds RLIMIT_MEMLOCK (ENOMEM)" if err.errno == errno.ENOMEM else _why(err)
                warn(f"{who}: locked memory (mlockall) {why}: pages may fault")
            else:
                undo.append(lambda: _libc_call("munlockall"))
                applied.append("mlockall")
        if priority:
            policy, param = os.sched_getscheduler(0), os.sched_getparam(0)
            try:
                os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
            except OSError as err:
                warn(
                    f"{who}: realtime priority (SCHED_FIFO {priority}) {_why(err)}: "
                    "the normal scheduler"
                )
            else:
                undo.append(lambda: os.sched_setscheduler(0, policy, param))
                applied.append(f"SCHED_FIFO {priority}")
                share = rt_share()
                if share is not None:  # the kernel throttles realtime tasks: stay under
                    guard = DutyGuard(
                        max(0.05, share - DUTY_MARGIN),
                        kernel_share=share,
                        warn=lambda line: warn(f"{who}: {line}"),
                    )
                    previous = guard_duty(guard)

                    def unguard(previous: DutyGuard | None = previous) -> None:
                        guard_duty(previous)

                    undo.append(unguard)
                    applied.append(f"processor share under {guard.limit:.0%}")
        yield applied
    finally:
        for step in reversed(undo):
            with contextlib.suppress(OSError):
                step()


def current_cpu() -> int | None:
    """The core the calling thread runs on now (``sched_getcpu``; None if unknown)."""
    try:
        cpu = int(ctypes.CDLL(None, use_errno=True).sched_getcpu())
    except (OSError, AttributeError):
        return None
    return cpu if cpu >= 0 else None


#: ``timing.lockstep_cores``: where a lockstep session's two processes run
LOCKSTEP_CORES = ("any", "shared", "split")


@contextlib.contextmanager
def pin_lockstep(
    peer_pid: int, mode: str, *, warn: Callable[[str], None] = _stderr
) -> Iterator[tuple[int, int] | None]:
    """While the block runs, the calling thread (the master's loop) on the core it
    runs on now, and process ``peer_pid`` (the virtual exoskeleton it spawned) on the
    same core (``shared``) or on another one (``split``).

    Lockstep is a strict alternation, so the two never need two cores at once: on one
    core a hand-over costs no wake-up across cores (≈ 90 µs each way on this
    project's VM, ``docs/performance.md``). On two, a wake-up never preempts the
    waker: the kernel puts a process woken through a FIFO on the waker's core, where
    it takes the core from the master for its whole turn. Yields (master's core,
    peer's core), or None if not pinned (the OS refused, or only one core: one line
    to ``warn``). The master's previous affinity is restored at the end; the peer's
    stays (it ends with the session). Threads started before (a log writer's) keep
    every core."""
    if mode not in ("shared", "split"):
        raise ValueError(f"lockstep cores must be 'shared' or 'split', got {mode!r}")
    allowed = sorted(os.sched_getaffinity(0))
    cpu = current_cpu()
    if cpu not in allowed:
        cpu = allowed[0]
    others = [c for c in allowed if c != cpu]
    what = f"lockstep {mode} cores"
    pinned: tuple[int, int] | None = None
    if mode == "split" and not others:
        warn(f"exo-hil: {what} not applied: only CPU {allowed} allowed to this process")
    else:
        peer_cpu = cpu if mode == "shared" else others[0]
        try:
            os.sched_setaffinity(0, {cpu})
        except OSError as err:
            warn(f"exo-hil: {what} (master on CPU {cpu}) {_why(err)}: not pinned")
        else:
            try:
                os.sched_setaffinity(peer_pid, {peer_cpu})
            except OSError as err:
                os.sched_setaffinity(0, allowed)
                warn(
                    f"exo-hil: {what} (the virtual exoskeleton, pid {peer_pid}, on CPU "
                    f"{peer_cpu}) {_why(err)}: not pinned"
                )
            else:
                pinned = (cpu, peer_cpu)
    try:
        yield pinned
    finally:
        if pinned is not None:
            with contextlib.suppress(OSError):
                os.sched_setaffinity(0, allowed)
