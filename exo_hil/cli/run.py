"""``exo-hil run``: a HIL session against the drives on a bus."""

from __future__ import annotations

import math
import os
import sys
import time
from collections.abc import Callable
from dataclasses import asdict
from pathlib import Path
from typing import Any

import click

from exo_hil.cli.options import (
    HELP,
    ConfigDefault,
    ShownDefault,
    channel_option,
    config_option,
    interface_option,
    overrides_from,
    profile_option,
    seed_option,
)
from exo_hil.cli.table import NO_DATA, Column, chatter_warnings, describe_bus, num, pick, render
from exo_hil.config import load_config
from exo_hil.config.schema import CLOCKS, QP_BACKENDS, SIM_MODES
from exo_hil.errors import UsageError
from exo_hil.metrics import Chatter
from exo_hil.output import check_outputs, strict_json, write_whole
from exo_hil.runtime.controllers import controller_names
from exo_hil.runtime.session import SessionResult

#: the columns of run's per-joint table
SUMMARY_COLUMNS = (
    Column("joint", left=True),
    Column("RMS vel err", "rad/s"),
    Column("RMS pos err", "rad"),
    Column("max|u|", "N·m"),
    Column("|u| limit", "N·m"),
    Column("max|Δu|/T", "N·m/s"),
    Column("rate limit", "N·m/s"),
    Column("at rate limit", "%"),
    Column("Δu sign flips", "%"),
    Column("clamps", "samples"),
)


def format_summary(res: SessionResult) -> str:
    """The end-of-run table: per-joint RMS, limits and chatter, then the session figures."""
    per_s = 1.0 / res.period_s if res.period_s > 0 else math.nan
    rows = []
    for i, name in enumerate(res.joints):
        rows.append(
            [
                name,
                num(pick(res.rms_velocity_error, i), 5),
                num(pick(res.rms_position_error, i), 5),
                num(pick(res.max_abs_u, i), 3),
                num(pick(res.u_limit, i), 2),
                num(pick(res.max_abs_du, i), 2, per_s),
                num(pick(res.du_limit, i), 2, per_s),
                num(pick(res.du_at_limit_share, i), 1, 100),
                num(pick(res.du_sign_flip_share, i), 1, 100),
                str(res.clamps_observed[i]) if i < len(res.clamps_observed) else NO_DATA,
            ]
        )
    lines = render(SUMMARY_COLUMNS, rows)
    lines += chatter_warnings(res.joints, res.du_at_limit_share, res.du_sign_flip_share)
    lines.append("")
    rejected = sum(res.rejected_frames.values())
    realtime = res.clock != "lockstep"
    jitter = (
        f"{res.jitter_p50_s * 1e6:.0f} / {res.jitter_p99_s * 1e6:.0f} µs"
        if realtime
        else f"{NO_DATA} (lockstep: no wall-clock deadline)"
    )

    # realtime: what of each period the master's own work took (the rest is headroom),
    # and its time on the processor, spins included (the kernel stops SCHED_FIFO loops
    # over its realtime share of a second)
    held = (
        f" (its spins held under {res.duty_limit:.0%}, below the kernel's realtime share)"
        if res.duty_limit
        else ""
    )
    work = [
        (
            "master work p50 / p99",
            f"{res.work_p50_s * 1e3:.2f} / {res.work_p99_s * 1e3:.2f} ms of the "
            f"{res.period_s * 1e3:g} ms period (a cycle less its wait for the slot)",
        ),
        (
            "master on processor",
            f"{res.cpu_share:.0%} of the run, at most {res.cpu_share_peak:.0%} in a second" + held,
        ),
    ]

    def listed(values: list[int]) -> str:
        return ", ".join(str(v) for v in values) if values else NO_DATA

    rows2 = [
        ("result", f"{res.reason} (exit {res.exit_code})"),
        ("bus", describe_bus(res.interface, res.channel, res.drives_simulated)),
        ("cycles", f"{res.cycles} ({res.run_cycles} on the trajectory)"),
        ("limit violations", str(res.limit_violations)),
        ("frames sent / received", f"{res.frames_sent} / {res.frames_received}"),
        ("frames rejected", f"{rejected} {res.rejected_frames if rejected else ''}".strip()),
        (
            "bus load (worst case)",
            f"{res.bus_load * 100:.1f} %" if res.bus_load is not None else NO_DATA,
        ),
        ("drive clamps / rejects", f"{listed(res.drive_clamps)} / {listed(res.drive_rejects)}"),
        ("wall time", f"{res.wall_s:.2f} s"),
        ("realtime factor", f"{res.realtime_factor:.1f}×" if res.wall_s > 0 else NO_DATA),
        ("jitter p50 / p99", jitter),
        ("overruns", str(res.overruns) if realtime else f"{NO_DATA} (lockstep)"),
        *(work if realtime else []),
        ("log", res.log_path or "none"),
    ]
    # what the session saw on the bus beyond its own traffic (only when there is any)
    if res.drive_report_violations:
        rows2.insert(4, ("drive reports", res.drive_report_violations[0]))
    if res.foreign_frames:
        rows2.insert(6, ("frames of other senders", str(res.foreign_frames)))
    width = max(len(k) for k, _ in rows2)
    lines += [f"{k:<{width}}  {v}" for k, v in rows2]
    return "\n".join(lines)


class Progress:
    """Progress of the run on stderr: a bar on a terminal, else a line every few seconds.

    The bar is made at the first report of the run phase, so its time estimate counts
    only run cycles (not the start-up and the move to the start pose), and
    :meth:`finish` fills it when the trajectory is done. Without a terminal a line is
    printed every ``every_s`` seconds or 10 % of the trajectory, whichever comes first.
    """

    def __init__(
        self,
        label: str,
        duration_s: float,
        *,
        tty: bool,
        every_s: float = 5.0,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.label, self.duration_s, self.tty = label, duration_s, tty
        self.every_s, self.clock = every_s, clock
        self.bar: Any = None
        self.done = 0
        self.total = 0
        self._t0 = 0.0
        self._last_t = 0.0
        self._last_tenth = 0

    def __call__(self, k: int, total: int) -> None:
        now = self.clock()
        if self.total == 0:
            self.total, self._t0, self._last_t = max(total, 1), now, now
            if self.tty:
                self.bar = click.progressbar(length=self.total, label=self.label, file=sys.stderr)
                self.bar.render_progress()
        if self.bar is not None:
            self.bar.update(k - self.done)
        else:
            tenth = 10 * k // self.total
            if tenth > self._last_tenth or now - self._last_t >= self.every_s:
                self._line(k, now)
                self._last_tenth, self._last_t = tenth, now
        self.done = k

    def _line(self, k: int, now: float) -> None:
        share = k / self.total
        elapsed = now - self._t0
        left = f", ~{elapsed / share - elapsed:.0f} s left" if 0 < share < 1 else ""
        click.echo(
            f"exo-hil run: {self.label}: {share * 100:3.0f} % "
            f"({share * self.duration_s:.1f} of {self.duration_s:g} s), "
            f"{elapsed:.1f} s elapsed{left}",
            err=True,
        )

    def finish(self, completed: int) -> None:
        """End the bar or the lines; ``completed`` run cycles were done."""
        if self.total == 0:
            return
        if completed > self.done:
            if self.bar is not None:
                self.bar.update(completed - self.done)
            else:
                self._line(completed, self.clock())
            self.done = completed
        if self.bar is not None:
            self.bar.render_finish()


def private_channel() -> str:
    """A channel name of this session alone, for the virtual exoskeleton it starts.

    ``vcan``-prefixed, so ``--interface auto`` makes it an exovcan bus; the pid keeps
    two sessions started at once in two terminals apart.
    """
    return f"vcan-run{os.getpid()}"


@click.command("run", context_settings=HELP)
@channel_option
@interface_option
@config_option
@click.option(
    "--controller",
    type=click.Choice(controller_names()),  # the registry's, at import
    default=None,
    cls=ConfigDefault,
    config_key="controller.name",
    help="Control law.",
)
@click.option(
    "--qp",
    type=click.Choice(QP_BACKENDS),
    default=None,
    cls=ConfigDefault,
    config_key="controller.qp",
    help="FFDL-MFACC QP backend.",
)
@click.option(
    "--clock",
    type=click.Choice(CLOCKS),
    default=None,
    cls=ConfigDefault,
    config_key="timing.clock",
    help="Cycle pacing: lockstep (deterministic, as fast as the processes allow) or "
    "realtime (the wall clock).",
)
@click.option(
    "--duration",
    type=float,
    default=None,
    metavar="S",
    cls=ConfigDefault,
    config_key="timing.duration_s",
    help="Trajectory length, s.",
)
@click.option(
    "--sim",
    type=click.Choice(SIM_MODES),
    default=None,
    cls=ConfigDefault,
    config_key="session.sim",
    help="Virtual exoskeleton: its own process, in this process, or none (real drives). "
    "Without --channel, a session that starts its own uses a channel of its own.",
)
@click.option(
    "--log",
    "log_path",
    metavar="PATH",
    default=None,
    cls=ShownDefault,
    shown="runs/<timestamp>-<config>.mcap",
    help="MCAP session log; none for no log.",
)
@click.option(
    "--summary-json",
    type=click.Path(dir_okay=False, path_type=Path),
    default=None,
    metavar="PATH",
    help="Also write every number of the session's result as JSON to PATH.",
)
@seed_option
@click.option(
    "--live",
    metavar="[HOST:]PORT",
    is_flag=False,
    flag_value="127.0.0.1:8765",
    default=None,
    help="Stream the log's channels to Foxglove (WebSocket) while the session runs"
    " [default: off; 127.0.0.1:8765 without a value].",
)
@profile_option
@click.pass_context
def command(
    ctx: click.Context,
    channel: str | None,
    interface: str | None,
    config_source: str | None,
    controller: str | None,
    qp: str | None,
    clock: str | None,
    duration: float | None,
    sim: str | None,
    log_path: str | None,
    summary_json: Path | None,
    seed: int | None,
    live: str | None,
    profile: str | None,
) -> None:
    """Run a HIL session: drives on the bus track the configured trajectory.

    By default the virtual exoskeleton is started as its own process on a channel of
    this session's own, the session runs the paper's Example 3 (5 joints,
    FFDL-MFACC, 20 s of the paper's trajectory) in lockstep, prints a summary and
    writes an MCAP log. A channel other than vcan* needs its interface: auto does
    not simulate can0. Exit codes: 0 completed, 1 any other error (e.g. a bus that
    cannot be opened, a log that cannot be written), 2 usage or config error,
    3 schedule over the bus-load budget, 4 drive fault, 5 drive timeout (or the
    virtual exoskeleton died), 6 E2E error burst, 7 controller fault, 8 drive
    settings refused, 9 drive settings changed, 10 session refused by the
    drives, 20 a drive reported values beyond the limits, 21 a second sender of the
    session's frames, 22 another drive master on the bus, 23 a status echoing a
    command never sent, 24 the bus failed, 130 interrupted.
    """
    from exo_hil.runtime.runner import RunOptions, default_log_path, run_session

    values = {
        "bus__channel": channel,
        "bus__interface": interface,
        "controller__name": controller,
        "controller__qp": qp,
        "timing__clock": clock,
        "timing__duration_s": duration,
        "session__sim": sim,
        "session__seed": seed,
        "drives__profile": profile,
    }
    cfg = load_config(config_source, overrides=overrides_from(**values))
    if (
        channel is None
        and "EXOHIL_BUS__CHANNEL" not in os.environ
        and cfg.session.sim != "none"
        and cfg.bus.interface in ("auto", "exovcan")
    ):
        # the session's own drives need no shared bus: two quick starts must not meet
        values["bus__channel"] = private_channel()
        cfg = load_config(config_source, overrides=overrides_from(**values))
    path: Path | None
    if log_path is None:
        path = default_log_path(cfg)
    elif log_path.lower() == "none":
        path = None
    else:
        path = Path(log_path)
    check_outputs([("--summary-json", summary_json)], others={"the session log": path})
    live_at = None
    if live is not None:
        from exo_hil.runtime.recorder import parse_live

        try:
            live_at = parse_live(live)
        except ValueError as err:
            raise UsageError(f"--live: {err}") from err
        click.echo(
            f"live view: ws://{live_at[0]}:{live_at[1]} (Foxglove: Open connection,"
            " Foxglove WebSocket)",
            err=True,
        )
    opts = RunOptions(log_path=path, sim=cfg.session.sim, live=live_at)
    progress = Progress(
        f"{cfg.name}: {cfg.controller.name}", cfg.timing.duration_s, tty=sys.stderr.isatty()
    )
    result: SessionResult | None = None
    try:
        result = run_session(cfg, opts, progress=progress)
    finally:
        progress.finish(result.run_cycles if result is not None else progress.done)
    click.echo(format_summary(result))
    if summary_json is not None:
        data = asdict(result)
        data["realtime_factor"] = result.realtime_factor
        data["chattering"] = Chatter(
            result.du_at_limit_share, result.du_sign_flip_share
        ).chattering()
        write_whole(summary_json, strict_json(data).encode(), "--summary-json")
    if result.exit_code != 0:
        click.echo(f"exo-hil: error: {result.reason}", err=True)
        ctx.exit(result.exit_code)
