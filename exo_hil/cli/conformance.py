"""``exo-hil conformance``: the safety conformance suite against the drives on a bus.

The command is the test master: it sends the SYNCs itself, paced at the configured
period (so lockstep and realtime drives both work), and runs every check of
:data:`exo_hil.conformance.CATALOG` (or ``--only`` some). Off a virtual bus
(``exovcan`` / ``virtual``) it refuses to command any torque unless
``--i-understand-this-moves-hardware`` is given. Exit 0 when every check passed
(skips allowed), 1 when any failed or could not run.
"""

from __future__ import annotations

import logging
import math
from pathlib import Path

import click

from exo_hil.cli.options import (
    HELP,
    CommaList,
    ConfigDefault,
    ShownDefault,
    channel_option,
    config_option,
    interface_option,
    joined,
    overrides_from,
    profile_option,
)
from exo_hil.config import load_config
from exo_hil.errors import UsageError
from exo_hil.output import check_outputs

_log = logging.getLogger(__name__)

CONFIRM_FLAG = "--i-understand-this-moves-hardware"


def _nodes(text: str | None) -> tuple[int, ...] | None:
    if not text:
        return None
    try:
        nodes = tuple(int(t) for t in text.split(",") if t.strip())
    except ValueError as err:
        raise UsageError(f"--nodes: expected node ids like 1,2,3, got {text!r}") from err
    if not nodes or any(not 1 <= n <= 8 for n in nodes) or len(set(nodes)) != len(nodes):
        raise UsageError(f"--nodes: expected distinct node ids in 1..8, got {text!r}")
    return nodes


def resolve_interface(channel: str, interface: str) -> str:
    """The python-can interface ``open_bus`` will use for ``interface`` (``auto`` resolved)."""
    from exo_hil.can.bus import resolve_interface as resolve

    return resolve(channel, interface)


@click.command("conformance", context_settings=HELP)
@channel_option
@interface_option
@click.option(
    "--nodes",
    "node_lists",
    metavar="ID[,ID…]",
    type=CommaList(),
    multiple=True,
    cls=ConfigDefault,
    config_key="robot.node_ids",
    help="Drives to test.",
)
@config_option
@click.option(
    "--clock",
    type=click.Choice(["lockstep", "realtime"]),
    default=None,
    help="How the drives keep time: lockstep (drive time = SYNCs · T, exact timing limits) "
    "or realtime (wall clock, limits with a margin).",
    cls=ShownDefault,
    shown="config's timing.clock on a virtual bus, realtime otherwise",
)
@click.option(
    "--json",
    "json_out",
    type=click.Path(dir_okay=False, path_type=Path),
    default=None,
    help="Write every result as JSON.",
)
@click.option(
    "--junit",
    "junit_out",
    type=click.Path(dir_okay=False, path_type=Path),
    default=None,
    help="Write JUnit XML (one testcase per check id).",
)
@click.option(
    "--only",
    "only_lists",
    metavar="ID[,ID…]",
    type=CommaList(),
    multiple=True,
    help="Run only these check ids (repeatable).",
)
@click.option(
    "--pace/--no-pace",
    default=True,
    show_default=True,
    help="SYNC at the configured period; --no-pace as fast as lockstep drives answer.",
)
@click.option(
    "--timing-margin",
    type=float,
    default=None,
    metavar="S",
    cls=ShownDefault,
    shown="0.01",
    help="Added to every timing limit on realtime drives, s.",
)
@click.option("--list", "list_checks", is_flag=True, help="List the checks and exit.")
@click.option(
    CONFIRM_FLAG,
    "confirmed",
    is_flag=True,
    help="Allow torque on a non-virtual bus (small torques, short pulses).",
)
@profile_option
def command(
    channel: str | None,
    interface: str | None,
    node_lists: tuple[tuple[str, ...], ...],
    config_source: str | None,
    clock: str | None,
    json_out: Path | None,
    junit_out: Path | None,
    only_lists: tuple[tuple[str, ...], ...],
    pace: bool,
    timing_margin: float | None,
    list_checks: bool,
    confirmed: bool,
    profile: str | None,
) -> None:
    """Prove that the drives keep every torque/slew limit and stop in time.

    Checks: torque amplitude and slew clamps, command watchdog (STO), e-stop and
    quick stop (SS1), E2E rejection of bad frames, the CiA 402 state machine, range
    of motion, limits and heartbeat read-back. Exit codes: 0 all passed, 1 a check
    failed, 2 usage/config error, 5 no drives answering.
    """
    from exo_hil.conformance import CATALOG, ConformanceFailure, select
    from exo_hil.conformance.suite import MOVING_IDS, READ_ONLY_IDS, VIRTUAL_INTERFACES

    if list_checks:
        for c in CATALOG:
            click.echo(
                f"{c.id:<13} {c.function:<24} {'moves ' if c.moves else 'static'}  {c.title}"
            )
        return
    only = joined(only_lists)
    ids = select(only)
    if timing_margin is not None and not (math.isfinite(timing_margin) and timing_margin >= 0):
        raise UsageError(f"--timing-margin: expected a finite value >= 0 s, got {timing_margin}")
    # found now, not after minutes of checks
    check_outputs([("--json", json_out), ("--junit", junit_out)])
    cfg = load_config(
        config_source,
        overrides=overrides_from(
            bus__channel=channel, bus__interface=interface, drives__profile=profile
        ),
    )
    chosen = resolve_interface(cfg.bus.channel, cfg.bus.interface)
    virtual = chosen in VIRTUAL_INTERFACES
    moving = [i for i in ids if i in MOVING_IDS]
    if moving and not virtual and not confirmed:
        raise UsageError(
            f"interface {chosen!r} is not a virtual bus: checks {', '.join(moving[:3])}… command "
            f"torque on real drives; pass {CONFIRM_FLAG} to allow it, or --only a subset of "
            f"the read-only checks ({','.join(READ_ONLY_IDS)})"
        )
    drive_clock = clock or (cfg.timing.clock if virtual else "realtime")
    nodes = _nodes(",".join(joined(node_lists))) or cfg.robot.node_ids
    from exo_hil.can.bus import open_bus
    from exo_hil.can.codec import Codec
    from exo_hil.conformance import Harness, SuiteSettings, run_suite
    from exo_hil.conformance.report import format_table, write_json, write_junit
    from exo_hil.keys import installation_key
    from exo_hil.profiles import drive_profile

    codec = Codec.load(cfg.bus.dbc)
    drives = drive_profile(cfg)
    for name in (
        "exo_hil.profiles.exo_master",
        "exo_hil.profiles.cia402_master",
        "exo_hil.profiles.moteus_master",
    ):
        master_log = logging.getLogger(name)
        if not master_log.isEnabledFor(logging.INFO):
            # the suite provokes drive faults on purpose: their EMCY warnings are expected
            master_log.setLevel(logging.ERROR)
    bus = open_bus(cfg.bus.channel, chosen, fd=drives.is_fd)
    try:
        harness = Harness(
            bus,
            codec,
            nodes,
            period_s=cfg.timing.period_s,
            drive_clock=drive_clock,
            pace=pace,
            status_timeout_s=max(1.0, 20 * cfg.timing.period_s),
            # the installation key authenticates the exo protocol only
            key=installation_key(create=False) if drives.name == "exo" else None,
            profile=drives,
            reply_timeout_s=cfg.session.param_timeout_s,
        )
        settings = SuiteSettings()
        if timing_margin is not None:
            settings = SuiteSettings(realtime_margin_s=timing_margin)
        suite = run_suite(
            harness, cfg, only=ids, settings=settings, channel=cfg.bus.channel, interface=chosen
        )
    finally:
        bus.shutdown()
    click.echo(format_table(suite))
    if json_out is not None:
        write_json(suite, json_out)
    if junit_out is not None:
        write_junit(suite, junit_out)
    if not suite.passed:
        raise ConformanceFailure(
            f"{len(suite.failed_ids)} of {len(suite.results)} conformance checks did not pass: "
            f"{', '.join(suite.failed_ids)}"
        )
