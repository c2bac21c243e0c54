"""``exo-hil firmware``: run the virtual exoskeleton on a CAN bus until interrupted.

The stand-in for the real robot: the joint drives of ``[robot] node_ids`` behind the
PyBullet plant, speaking the drive protocol on ``--bus``. SIGINT or SIGTERM shut it
down cleanly (bus closed, exit 0); so does the death of the parent process. Defect
injection (``--defect``) also needs ``EXOHIL_ALLOW_DEFECTS=1`` in the environment.
"""

from __future__ import annotations

import gc
import logging
import os
import signal
import sys
import threading
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager, nullcontext
from types import FrameType

import click

from exo_hil.cli.options import (
    HELP,
    CommaList,
    ConfigDefault,
    channel_option,
    config_option,
    interface_option,
    joined,
    overrides_from,
    profile_option,
    seed_option,
)
from exo_hil.config import load_config

_log = logging.getLogger(__name__)

DEFECT_NAMES = (
    "torque_clamp_off",
    "slew_clamp_off",
    "watchdog_off",
    "e2e_check_off",
    "estop_ignored",
    "fault_latch_off",
    "mac_check_off",
)


def serve(
    channel: str | None = None,
    *,
    interface: str | None = None,
    config_source: str | None = None,
    clock: str | None = None,
    seed: int | None = None,
    defects: Sequence[str] = (),
    profile: str | None = None,
    stop: threading.Event | None = None,
    ready: threading.Event | None = None,
    on_ready: Callable[[str], None] | None = None,
) -> None:
    """Open the bus and run the virtual exoskeleton until ``stop`` is set.

    Everything not given comes from the config (``bus.channel``, ``bus.interface``,
    ``timing.clock``, ``session.seed``). ``ready`` is set, and ``on_ready`` called with
    a one-line description (drives, interface, channel, clock), once the drives are on
    the bus (their boot-up heartbeats sent). Raises
    :class:`~exo_hil.errors.ExoHilError` subclasses (config, bus, defect switch, model).
    """
    from exo_hil.can.batch import set_spin
    from exo_hil.can.bus import open_bus, resolve_interface
    from exo_hil.can.codec import Codec
    from exo_hil.keys import installation_key
    from exo_hil.profiles import drive_profile
    from exo_hil.runtime.clock import realtime_os, wait_spin
    from exo_hil.runtime.exoskeleton_spec import exoskeleton_spec
    from firmware_sim.profiles import virtual_exoskeleton

    cfg = load_config(
        config_source,
        overrides=overrides_from(
            bus__channel=channel,
            bus__interface=interface,
            session__seed=seed,
            drives__profile=profile,
        ),
    )
    # the exo profile's codec is loaded once (a second load costs a second)
    codec = Codec.load(cfg.bus.dbc) if cfg.drives.profile == "exo" else None
    is_fd = codec.is_fd if codec is not None else drive_profile(cfg).is_fd
    key = installation_key(create=True) if codec is not None else None
    stop = stop or threading.Event()
    interface = resolve_interface(cfg.bus.channel, cfg.bus.interface)
    bus = open_bus(cfg.bus.channel, cfg.bus.interface, fd=is_fd)
    spin, cap = wait_spin(
        cfg.timing.spin_us, cfg.timing.lockstep_spin_max_us, clock or cfg.timing.clock
    )
    set_spin(bus, spin, adaptive_max_s=cap)
    try:
        exo = virtual_exoskeleton(
            bus,
            exoskeleton_spec(cfg),
            codec=codec,
            clock=clock or cfg.timing.clock,
            seed=cfg.session.seed,
            defects=defects,
            key=key,
        )
        try:
            _log.info(
                "virtual exoskeleton: %d %s drives %s on %s (%s clock, %s)",
                cfg.robot.n,
                cfg.drives.profile,
                list(cfg.robot.node_ids),
                cfg.bus.channel,
                exo.clock,
                cfg.drives.apply_at,
            )
            if ready is not None:
                ready.set()
            if on_ready is not None:
                on_ready(
                    f"{cfg.robot.n} drives {list(cfg.robot.node_ids)} on {interface} "
                    f"{cfg.bus.channel!r} ({exo.clock} clock)"
                )
            gc.collect()
            gc.freeze()  # the long-lived state stays out of every later collection
            t = cfg.timing
            realtime = (
                realtime_os(
                    "drives",
                    priority=t.realtime_priority,
                    lock_memory=t.lock_memory,
                    affinity=t.cpu_affinity,
                )
                if exo.clock == "realtime"
                else nullcontext()
            )
            with realtime:
                exo.run(stop)
        finally:
            exo.close()
    finally:
        bus.shutdown()
        _log.info("virtual exoskeleton stopped; bus %s closed", cfg.bus.channel)


def _signal_ready(fd: int) -> None:
    """Tell the spawning session that the drives are on the bus (and close the pipe)."""
    from exo_hil.runtime.process import READY_LINE

    try:
        os.write(fd, READY_LINE)
        os.close(fd)
    except OSError as err:  # the session is gone: the parent watch stops us
        _log.warning("ready pipe %d: %s", fd, err.strerror or err)


@contextmanager
def _stop_on_signals(stop: threading.Event) -> Iterator[None]:
    if threading.current_thread() is not threading.main_thread():
        yield  # signal handlers can only be set from the main thread
        return

    def handler(signum: int, frame: FrameType | None) -> None:
        _log.info("signal %d: stopping", signum)
        stop.set()

    old = {s: signal.signal(s, handler) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield
    finally:
        for s, h in old.items():
            signal.signal(s, h)


def _stop_when_orphaned(stop: threading.Event) -> None:
    """Stop when the parent process is gone (a spawner killed without cleaning up)."""
    from exo_hil.runtime.process import watch_parent

    parent = os.getppid()

    def gone() -> None:
        _log.warning("parent process %d is gone: stopping", parent)
        stop.set()

    watch_parent(gone, parent=parent, stop=stop)


@click.command("firmware", context_settings=HELP)
@channel_option
@interface_option
@config_option
@click.option(
    "--clock",
    type=click.Choice(["lockstep", "realtime"]),
    default=None,
    cls=ConfigDefault,
    config_key="timing.clock",
    help="lockstep: one physics period per SYNC (deterministic); realtime: physics on "
    "the wall clock.",
)
@seed_option
@click.option(
    "--defect",
    "defects",
    multiple=True,
    type=CommaList(DEFECT_NAMES),
    metavar="NAME[,NAME…]",
    help="Break safety functions on purpose, to test the tests (repeatable): "
    f"{', '.join(DEFECT_NAMES)}. Refused unless EXOHIL_ALLOW_DEFECTS=1.",
)
@click.option(
    "--ready-fd",
    type=click.IntRange(min=0),
    default=None,
    hidden=True,  # the spawning session's handshake (exo_hil.runtime.runner)
    help="Write 'ready' to this file descriptor once the drives are on the bus.",
)
@profile_option
def command(
    channel: str | None,
    interface: str | None,
    config_source: str | None,
    clock: str | None,
    seed: int | None,
    defects: tuple[tuple[str, ...], ...],
    ready_fd: int | None,
    profile: str | None,
) -> None:
    """Run the virtual exoskeleton (drives + plant + patient) until interrupted.

    Prints one line when its drives are on the bus ("exo-hil firmware: ready: …").
    """
    stop = threading.Event()
    _stop_when_orphaned(stop)

    def announce(what: str) -> None:
        click.echo(f"exo-hil firmware: ready: {what}")
        sys.stdout.flush()
        if ready_fd is not None:
            _signal_ready(ready_fd)

    with _stop_on_signals(stop):
        serve(
            channel,
            interface=interface,
            config_source=config_source,
            clock=clock,
            seed=seed,
            defects=joined(defects),
            profile=profile,
            stop=stop,
            on_ready=announce,
        )
