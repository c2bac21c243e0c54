"""The virtual exoskeleton: n joint drives + PyBullet plant + patient behind one CAN bus.

On the bus it behaves like a set of real drives (``dbc/exo.dbc`` through the shared
codec). Two clocks:

- ``lockstep``: the physics advances exactly one period T per SYNC; the drives' clock
  is ``t_k = k·T`` at SYNC k (k = 0, 1, …) and stays there until the next SYNC. A run
  is deterministic and as fast as the processes allow.
- ``realtime``: the drives' clock is the wall clock, so a stalled controller meets
  the watchdog as on hardware. The physics is phase-locked to the SYNCs, as a drive
  in cyclic synchronous mode locks its control loop to SYNC: each SYNC runs the
  period after it exactly as in lockstep (so the transport delay is the same one
  sample), and when no SYNC has come 1.5 T after the last one the physics runs on by
  itself, one period per T of wall time, under the torque in effect (sync loss: the
  arm does not freeze because the master stalled).

Timing within a cycle (``drives.apply_at``), lockstep:

- ``sync`` (CANopen): on SYNC k every drive samples the encoder (state at t_k),
  latches the newest command received since SYNC k−1 and sends its status; then the
  physics advances [t_k, t_k + T] under that torque.
- ``receipt`` (ideal drives): a command takes effect when received; on SYNC k the
  physics first advances [t_{k−1}, t_k] under the torque in effect, then the drives
  sample and send their status (y(k) responds to the command of cycle k−1).
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections.abc import Callable, Iterable, Mapping
from typing import Any

import can

from exo_hil.can.batch import RecvBatch, SendBatch, batch_io
from exo_hil.can.codec import Codec
from exo_hil.can.messages import DriveState, Message
from exo_hil.can.vbus.spin import DUTY_WINDOW_S, duty_guard
from exo_hil.errors import FirmwareError
from firmware_sim.bank import make_bank
from firmware_sim.bus_side import REJECT_REASONS, BusSide, reject_reason, status_window
from firmware_sim.defects import parse_defects
from firmware_sim.drive import DriveCounters, DriveSettings, ReferenceDrive
from firmware_sim.patient import Patient
from firmware_sim.plant import DriveTrain, Plant
from firmware_sim.spec import ExoskeletonSpec

__all__ = ["CLOCKS", "REJECT_REASONS", "VirtualExoskeleton", "reject_reason"]

_log = logging.getLogger(__name__)

CLOCKS = ("lockstep", "realtime")
_MAX_CATCH_UP = 50  # realtime: periods of physics run at once before skipping ahead
#: in realtime, the frames handled in a row before the physics periods that fell due
#: are run (a flood of frames would otherwise delay them, and the drives' watchdog)
_TICK_EVERY_FRAMES = 32
#: realtime: the physics runs on alone this long after a SYNC. Two periods, not less:
#: the master's clock counts a cycle late by less than a period as on time (its log
#: time is the slot's), and one late by a period or more as an overrun that skips its
#: slots. With the physics alone after 2 T, the drives take no more slew steps between
#: two SYNCs than the master's log counts periods between them (the periods the
#: physics runs alone are the slots the master skipped), so the audit of the applied
#: torque against the rate limit holds; after 1.5 T, a SYNC 1.6 T late (on time for
#: the master) came after an extra step: two steps in one logged period.
_SYNC_LOSS_PERIODS = 2.0


def _no_bus_send(msgs: object) -> None:
    raise FirmwareError("the virtual exoskeleton has no bus")


def _no_bus_recv(timeout: float | None) -> list[can.Message]:
    raise FirmwareError("the virtual exoskeleton has no bus")


class VirtualExoskeleton(BusSide):
    """The drives of ``spec.node_ids`` in front of the plant and the patient.

    Parameters
    ----------
    bus
        Where frames come from and replies go; None to drive it with :meth:`process`
        only (benchmarks, unit tests).
    codec
        The shared codec (:meth:`exo_hil.can.codec.Codec.load`).
    spec
        What it reads of the configuration (node ids, period, drives, plant, patient:
        :func:`exo_hil.runtime.exoskeleton_spec.exoskeleton_spec` builds it).
    clock
        ``"lockstep"`` or ``"realtime"``.
    seed
        Seed of every random source (encoder noise, voluntary effort).
    defects
        Extra defect names on top of ``spec.drives.defects`` (need
        ``EXOHIL_ALLOW_DEFECTS=1`` in ``environ``).
    environ
        Environment for the defect switch (default ``os.environ``).
    time_source
        Wall clock for ``realtime`` and the idle heartbeat (default ``time.monotonic``).
    key
        The installation key (:mod:`exo_hil.keys`): the drives then take SYNCs,
        commands and parameter requests only authenticated (MAC) and fresh within a
        session a master started (:mod:`exo_hil.can.secoc`). None: no MAC is checked
        (a model for unit tests; every CLI path passes a key), and until a session
        starts frames are checked by the E2E counter alone.
    nonce_source
        Random bytes for the drives' session challenges (tests may pin it).
    compiled_drives
        Step the drives as the compiled :class:`~firmware_sim.bank.DriveBank` (True)
        or as scalar reference drives (False; the same frames, bit for bit). None:
        the bank in realtime, the scalar drives in lockstep
        (:func:`~firmware_sim.bank.make_bank` says why).
    """

    def __init__(
        self,
        bus: can.BusABC | None,
        codec: Codec,
        spec: ExoskeletonSpec,
        *,
        clock: str = "lockstep",
        seed: int = 0,
        defects: Iterable[str] = (),
        environ: Mapping[str, str] | None = None,
        time_source: Callable[[], float] = time.monotonic,
        key: bytes | None = None,
        nonce_source: Callable[[int], bytes] | None = None,
        compiled_drives: bool | None = None,
    ) -> None:
        if clock not in CLOCKS:
            raise FirmwareError(f"clock: expected one of {', '.join(CLOCKS)}, got {clock!r}")
        self.bus = bus
        # the bus's batch send and receive (exo_hil.can.batch), resolved for the bus in use
        self._batch_bus: can.BusABC | None = None
        self._send_batch: SendBatch = _no_bus_send
        self._recv_batch: RecvBatch = _no_bus_recv
        self.codec = codec
        self.spec = spec
        self.clock = clock
        self._realtime = clock == "realtime"
        self.seed = seed
        self._now_wall = time_source
        # realtime on the real clock: a command counts from when it arrived on the bus
        # (its timestamp), not from when this process got to read it (see _arrival)
        self._arrivals = self._realtime and time_source is time.monotonic
        self.period_s = spec.period_s
        n = spec.n
        self.n = n
        self.defects = parse_defects([*spec.drives.defects, *defects], environ)
        dp = spec.drives
        range_check = dp.range_check == "on" or (
            dp.range_check == "auto" and spec.plant.model == "realistic"
        )
        nodes = spec.node_ids
        #: the drives, stepped as one (the compiled bank in realtime: see make_bank)
        self.bank = make_bank(
            self._realtime if compiled_drives is None else compiled_drives,
            nodes,
            [DriveSettings.from_params(dp, i, range_check=range_check) for i in range(n)],
            period_s=self.period_s,
            counter_modulus=codec.counter_modulus,
            defects=int(self.defects),
            seeds=[seed * 1000 + i + 1 for i in range(n)],
            windows=[status_window(codec, node) for node in nodes],
        )
        self.drives: tuple[ReferenceDrive, ...] = self.bank.drives
        self._listen(codec, key, nonce_source)
        self.receipt = dp.apply_at == "receipt"
        # the drives recompute their torque at the end of an interval unless a latch
        # follows before the next commit anyway (lockstep, apply_at "sync")
        self._recompute = self.receipt or self._realtime
        self.train = DriveTrain.from_params(dp, n)
        self._gear_losses = not self.train.lossless
        self.plant = Plant(
            spec.plant,
            n,
            period_s=self.period_s,
            q0=spec.plant.initial_pose_rad,
            armature_kg_m2=self.train.armature_kg_m2,
        )
        self.patient = Patient(spec.patient, n, period_s=self.period_s, seed=seed + 7919)
        self._patient_on = self.patient.active
        self.cycles = 0  # SYNCs handled
        self.ticks = 0  # physics periods run
        self._t = 0.0  # the drives' clock
        self._tx: list[Message] = []
        self._wall0 = time_source()
        self._last_activity = self._wall0
        self._closed = False
        self._prepared = False  # receipt mode: the first SYNC has no interval before it
        # realtime: when the physics runs on without SYNCs (sync loss)
        self._next_free_wall = self._wall0 + self.period_s
        self._ticks_sampled = -1  # physics ticks at the previous sample (none yet: -1)
        self._free_since_sync = False
        if self.defects:
            _log.warning(
                "virtual exoskeleton started WITH DEFECTS (mask 0x%02X): not a safe drive set",
                int(self.defects),
            )
        # realtime: the longest a frame waited for this process, this second and the
        # one before (what a watchdog trip is told against: _watchdog_tripped)
        self._waited = [0.0, 0.0]
        self._waited_until = self._wall0 + 1.0
        self._last_wait = 0.0  # how long the last frame read waited for this process
        self._sync_read = (0.0, 0.0)  # the last SYNC's arrival (drives' clock), its wait
        if self._realtime:
            for d in self.drives:
                d.on_watchdog = self._watchdog_tripped
        for d in self.drives:
            d.boot(0.0)
        self._collect()
        self._flush()

    # -- state for tests ------------------------------------------------------------
    @property
    def q(self) -> list[float]:
        """True joint positions of the plant [rad]."""
        return list(self.plant.q)

    @property
    def dq(self) -> list[float]:
        """True joint velocities of the plant [rad/s]."""
        return list(self.plant.dq)

    @property
    def time_s(self) -> float:
        """The drives' clock [s]."""
        return self._t

    def counters(self) -> list[DriveCounters]:
        """Each drive's counters (clamps, rejects by reason, state, faults)."""
        return [d.counters() for d in self.drives]

    # -- frames ---------------------------------------------------------------------
    def process(self, frame: can.Message) -> list[can.Message]:
        """Handle one frame and return the frames to send (no bus involved).

        For ``lockstep`` (benchmarks, tests); in ``realtime`` only :meth:`poll` and
        :meth:`run` advance the physics.
        """
        self._handle(frame)
        return self._encode() if self._tx else []

    def _arrival(self, frame: can.Message) -> float:
        """Realtime, on the real clock: when ``frame`` arrived, from its bus timestamp
        (the sender's or the kernel's wall clock), within [the last period's start,
        now]. A real drive's watchdog runs on its own processor; this process may be
        held up by the host for longer than the watchdog's timeout while its master
        keeps sending, and the commands that waited for it came on time: counted from
        when they are read, they tripped the watchdog (an ASMC session safe-stopped on
        a master that was never late). A master that was silent still trips it: the
        silence a command ends is judged at its arrival (``meet_watchdog``)."""
        if not self._arrivals or not frame.timestamp:
            return self._t
        now = self._now_wall()
        waited = self._last_wait = time.time() - frame.timestamp
        if waited > self._waited[0]:
            self._waited[0] = waited
        at = now - waited - self._wall0
        return min(max(self._t, at), now - self._wall0)

    def _flush(self) -> None:
        if self.bus is None:
            self._tx.clear()
            return
        frames = self._encode()
        if self._batch_bus is not self.bus:
            self._batch_bus = self.bus
            self._send_batch, self._recv_batch = batch_io(self.bus)
        self._send_batch(frames)  # exovcan: one hand-over, one wake-up of the master

    # -- the cycle --------------------------------------------------------------------
    def _on_sync(self, at: float) -> None:
        # realtime on the real clock: the SYNC's own time is its arrival (a SYNC that
        # waited for this process samples in the period it was sent in)
        wall = self._now_wall()
        if self._arrivals:
            wall = min(wall, at + self._wall0)
            self._sync_read = (at, self._last_wait)
        self._last_activity = wall
        realtime = self._realtime
        if realtime:
            self._next_free_wall = wall + _SYNC_LOSS_PERIODS * self.period_s
        if self.receipt:
            # the interval before this SYNC, unless sync loss already ran the physics
            if self._prepared and not self._free_since_sync:
                self._advance()
            self._prepared = True
            self._free_since_sync = False
            self._t = wall - self._wall0 if realtime else self.cycles * self.period_s
            self._sample_and_report(self._t)
        else:
            now = self._t = wall - self._wall0 if realtime else self.cycles * self.period_s
            self._sample_and_report(now)
            # the statuses leave before the physics runs: the master computes the
            # next command while this process integrates the coming period
            if self.bus is not None:
                self._flush()
            self._advance()
        self.cycles += 1

    def _sample_and_report(self, now: float) -> None:
        tx = self._tx
        # physics periods since the previous sample: 1 but after a realtime sync loss
        periods = self.ticks - self._ticks_sampled
        self._ticks_sampled = self.ticks
        tx += self.bank.on_sync(self.plant.q, now, periods)

    def _advance(self) -> None:
        """Run the physics for one more period under the torques in effect."""
        plant = self.plant
        dq = plant.dq
        bank = self.bank
        torques = bank.commit(dq)
        if self._gear_losses:
            loss = self.train.gear_losses(bank.applied_torques(), dq)
            torques = [a - b for a, b in zip(torques, loss, strict=True)]
        if self._patient_on:
            t_start = self.ticks * self.period_s
            extra = self.patient.torques(t_start, plant.q, dq)
            torques = [a + b for a, b in zip(torques, extra, strict=True)]
        plant.step(torques)
        bank.end_interval(self._recompute)
        self.ticks += 1

    # -- cooperative API ----------------------------------------------------------------
    def poll(self, timeout_s: float = 0.0) -> int:
        """Handle every frame available, waiting at most ``timeout_s`` for the first.

        Replies are sent on the bus. In ``realtime`` the physics periods that fell due
        are run as well. Returns the number of frames handled.
        """
        bus = self.bus
        if bus is None or self._closed:
            return 0
        if self.clock == "realtime":
            # The physics periods that fell due run after the frames waiting (below): a
            # SYNC that came while this process was held up is the master's, on time,
            # and each SYNC starts its own period (run first, they would add steps the
            # master's log has no period for). A master that was silent that long still
            # meets the watchdog: the silence its next command ends is judged first
            # (BusSide._handle, ReferenceDrive.meet_watchdog).
            timeout_s = min(timeout_s, max(0.0, self._next_free_wall - self._now_wall()))
        handled = 0
        realtime = self.clock == "realtime"
        if self._batch_bus is not bus:
            self._batch_bus = bus
            self._send_batch, self._recv_batch = batch_io(bus)
        # realtime: when the bus was last found with nothing more to read. The periods
        # that fell due run up to then, not up to now: held up after its last receive,
        # this process has commands waiting that a drive on its own processor had
        # already seen (read the clock after the receive, and they tripped the watchdog
        # of drives whose master was never late)
        drained = waited_from = self._now_wall()
        frames = self._recv_batch(timeout_s)  # a cycle's frames in one hand-over
        while frames:
            for frame in frames:
                self._handle(frame)
                handled += 1
                if self._tx:
                    self._flush()
                if realtime and not handled % _TICK_EVERY_FRAMES:
                    # a babbling node must not hold the physics, and with it the watchdog
                    # (on the real clock: the periods due by this frame's arrival, not
                    # by now: frames that waited for this process come after them)
                    self._run_due_ticks(
                        self._arrival(frame) + self._wall0 if self._arrivals else None
                    )
            if realtime:
                drained = self._now_wall()
            frames = self._recv_batch(0.0)
        if realtime:
            self._run_due_ticks(drained)
            now = self._now_wall()
            if now >= self._waited_until:
                self._waited_until = now + 1.0
                self._waited[1], self._waited[0] = self._waited[0], 0.0
        elif not handled:
            self._idle_heartbeat(waited_from)
        if self._tx:
            self._flush()
        return handled

    def _watchdog_tripped(self, drive: ReferenceDrive, now_s: float, last_valid_s: float) -> None:
        """Realtime: say whose silence tripped ``drive``'s command watchdog. The drives
        judge it on the bus's clock (a frame counts from its arrival), so a trip is a
        silence on the bus; the longest a frame waited for this process tells a host
        stall here apart (the master's log cannot: it is stamped with its cycles), and
        how long the SYNC of that silence waited for it says whose silence it was: a
        master waits for the statuses that SYNC asks for before it commands, so a drives'
        process held up longer than the timeout trips them by itself."""
        wall_offset = time.time() - self._now_wall() + self._wall0
        silence = now_s - last_valid_s
        sync_at, sync_wait = self._sync_read
        # how long a SYNC of the silence waited for this process: the master's statuses
        # were that late, and a master waits for them before it commands
        held = sync_wait if last_valid_s < sync_at <= now_s else 0.0
        timeout = drive.settings.watchdog_timeout_s
        if held > 0.0 and silence - held <= timeout:
            verdict = (
                f"this process was itself held up {held * 1e3:.1f} ms of that silence, a "
                "stall of this host (a master waits for the drives' statuses before it "
                "commands: drives on processors of their own would have answered in time)"
            )
        else:
            verdict = (
                f"the master was silent (this process was held up {held * 1e3:.1f} ms of "
                "that silence)"
            )
        _log.warning(
            "drive %d: command watchdog tripped at %.4f s (wall clock %.4f): no valid "
            "command for %.1f ms (timeout %.1f ms; the last one arrived at %.4f s); "
            "frames waited up to %.1f ms for this process in the last 1-2 s: %s%s",
            drive.node,
            now_s,
            now_s + wall_offset,
            silence * 1e3,
            timeout * 1e3,
            last_valid_s,
            max(self._waited) * 1e3,
            verdict,
            _processor_share(),
        )

    def _idle_heartbeat(self, waited_from: float) -> None:
        # Lockstep without SYNCs: the drives' clock stands still, but a master waiting
        # for heartbeats must still see them -- send them on the wall clock. Only when
        # the wait that found nothing began a heartbeat period after the last SYNC:
        # then the master, too, has sent no SYNC for that long (what HB-PER-01 tells
        # apart). Measured at the wait's end, a slow host's delay between the empty
        # receive and the clock read would count as the master's silence.
        now = self._now_wall()
        if waited_from - self._last_activity >= self.spec.drives.heartbeat_period_s:
            self._last_activity = now
            for d in self.drives:
                d.send_heartbeat()
            self._collect()

    def _run_due_ticks(self, until: float | None = None) -> None:
        # realtime sync loss: no SYNC for 2 T -- the physics runs on by itself, up to
        # wall time ``until`` (default: now)
        wall = self._now_wall() if until is None else until
        late = wall - self._next_free_wall
        if late <= 0.0:
            return
        period = self.period_s
        elapsed = int(late / period) + 1  # periods whose start has passed
        self._next_free_wall += elapsed * period
        due = elapsed
        if due > _MAX_CATCH_UP:
            _log.warning("realtime physics %d periods late: skipping ahead", due)
            self.ticks += due - _MAX_CATCH_UP
            due = _MAX_CATCH_UP
        self._free_since_sync = True
        now = self._t = wall - self._wall0
        # a new fault is reported at once, once these periods have run: they run now
        # in a burst when this process was held up, and a status from inside the burst
        # would reach the master in the same period as the one after it, with the slew
        # steps between them in no period of the master's log
        before = [d.faults for d in self.drives]
        for _ in range(due):
            self._advance()
            for d in self.drives:
                d.tick(now)
            self._collect()
        changed = [d for d, f in zip(self.drives, before, strict=True) if d.faults != f]
        if changed:
            for d in changed:
                d.outbox.append(d.status())
            self._collect()

    def run(self, stop: threading.Event | None = None) -> None:
        """Serve the bus until ``stop`` is set (blocking; used by the process mode);
        then bring the drives to their safe state (:meth:`safe_stop`) before returning."""
        stop = stop or threading.Event()
        if self._realtime and not self.cycles:
            # the physics runs on from when the serving starts: the time this process
            # took to come to it (its memory locked, its priority set) ran no period late
            self._next_free_wall = max(self._next_free_wall, self._now_wall() + self.period_s)
        try:
            while not stop.is_set() and not self._closed:
                self.poll(0.05 if self.clock == "lockstep" else self.period_s)
        finally:
            self.safe_stop()

    def safe_stop(self) -> bool:
        """Before the simulator exits (its master gone, a signal): every drive that may
        still apply torque meets its command watchdog now, as it would once commands
        stop coming (in lockstep the drives' clock stands still without SYNCs, so it
        never would), its torque goes to zero by its stop mode (STO at once, SS1 at the
        rate limit), and it reports that safe state on the bus: its emergency, then a
        status. Returns True if any drive had to be stopped. Idempotent."""
        if self._closed:
            return False
        moving = (DriveState.ENABLED, DriveState.QUICK_STOP)
        active = [d for d in self.drives if d.state in moving or d.torque_nm != 0.0]
        if not active:
            return False
        later = self._t + self.period_s
        for d in active:
            d.tick(later + d.settings.watchdog_timeout_s)
        # SS1 and quick stop ramp over physics periods: run them out (bounded)
        steps = [d.settings.rate_limit_nm_s * self.period_s for d in active]
        most = max(
            (abs(d.torque_nm) / s for d, s in zip(active, steps, strict=True) if s > 0), default=0.0
        )
        for _ in range(math.ceil(most) + 2 if math.isfinite(most) else 0):
            if all(d.torque_nm == 0.0 for d in active):
                break
            self._advance()
        self._collect()
        self._tx += [d.status() for d in active]
        try:
            self._flush()
        except (can.CanError, OSError) as err:  # the bus itself is gone: nothing to tell
            _log.warning("safe state of the drives not reported on the bus: %s", err)
            self._tx.clear()
            return True
        _log.warning(
            "stopping: drive(s) %s brought to their safe state (%s)",
            [d.node for d in active],
            ", ".join(f"{d.node}: {d.state.name} {d.faults!r}" for d in active),
        )
        return True

    def close(self) -> None:
        """Stop the physics (the bus belongs to the caller). Idempotent."""
        if not self._closed:
            self._closed = True
            self._summarise_rejects()
            self.plant.close()

    def __enter__(self) -> VirtualExoskeleton:
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()


def _processor_share() -> str:
    """Under SCHED_FIFO with the spins guarded: the most this process's loop was on the
    processor in a guard window of the last second (at the kernel's realtime share
    the kernel stops it; under the guard's limit a stall was the host's)."""
    guard = duty_guard()
    if guard is None:
        return ""
    return (
        f"; this process on the processor at most {guard.recent_peak():.0%} of any "
        f"{DUTY_WINDOW_S * 1e3:.0f} ms in the last second (its spins held under "
        f"{guard.limit:.0%})"
    )
