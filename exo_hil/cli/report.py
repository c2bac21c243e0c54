"""``exo-hil report``: RMS tables, a limits audit and figures from session logs."""

from __future__ import annotations

import math
from pathlib import Path

import click

from exo_hil.cli.options import HELP, ShownDefault
from exo_hil.cli.table import NO_DATA, Column, chatter_warnings, describe_bus, num, pick, render
from exo_hil.errors import AuditFailure, NoVerdictError, UsageError
from exo_hil.output import strict_json
from exo_hil.report.analysis import Analysis, analyze, gc_paused, read_for_report
from exo_hil.report.timing import describe as describe_timing

#: exit code of a report whose audit of some log finds a limit violation
EXIT_FAIL = AuditFailure.exit_code
#: exit code of a report whose audit of some log gives no verdict (NO DATA, INCOMPLETE)
EXIT_NO_VERDICT = NoVerdictError.exit_code


def report_json(analyses: list[Analysis], figures: list[Path]) -> str:
    """The analyses as strict JSON: a number without a value (NaN) is ``null``."""
    return strict_json(
        {"logs": [a.to_json() for a in analyses], "figures": [str(f) for f in figures]}
    )


def _rms_table(analyses: list[Analysis], title: str, unit: str, attr: str) -> list[str]:
    """One RMS table: a column per log (its full label), ratios to the first log; a
    row per joint by name (the first log's, then any other log's), so logs of other
    exoskeletons line up by joint, and a joint a log does not have reads as no data."""
    base = analyses[0]
    many = len(analyses) > 1
    columns = [Column("joint", left=True)] + [Column(a.label, unit) for a in analyses]
    joints = list(dict.fromkeys(j for a in analyses for j in a.joints))

    def value(a: Analysis, joint: str) -> float | None:
        return pick(getattr(a, attr), a.joints.index(joint)) if joint in a.joints else None

    rows = []
    for joint in joints:
        ref = value(base, joint)
        row = [joint]
        for a in analyses:
            v = value(a, joint)
            cell = num(v, 5)
            if many and attr == "rms_velocity_error":
                ratio = v / ref if v is not None and ref else None
                cell += f" ({num(ratio, 2)}×)" if cell != NO_DATA else ""
            row.append(cell)
        rows.append(row)
    head = title + (", ratio to the first log in brackets" if many and "velocity" in title else "")
    return [head, *render(columns, rows)]


#: the columns of a log's limits audit
AUDIT_COLUMNS = (
    Column("joint", left=True),
    Column("max|u|", "N·m"),
    Column("|u| limit", "N·m"),
    Column("max|Δu|/T", "N·m/s"),
    Column("rate limit", "N·m/s"),
    Column("violations", "samples"),
    Column("applied max|u|", "N·m"),
    Column("applied max|Δu|/T", "N·m/s"),
    Column("at rate limit", "%"),
    Column("Δu sign flips", "%"),
)


def _audit_rows(a: Analysis) -> list[list[str]]:
    per_s = 1.0 / a.period_s if a.period_s > 0 else float("nan")
    rows = []
    for i, au in enumerate(a.audit):
        sent, seen = a.commands > 0, a.statuses > 0  # no frame: no value, not 0.000
        rows.append(
            [
                au.joint,
                num(au.max_abs_u if sent else None, 3),
                num(au.u_limit, 2),
                num(au.max_abs_du if sent else None, 2, per_s),
                num(au.du_limit, 2, per_s),
                str(au.violations_u + au.violations_du + au.violations_applied),
                num(au.max_abs_applied if seen else None, 3),
                num(au.max_abs_applied_du if seen else None, 2, per_s),
                num(pick(a.du_at_limit_share, i), 1, 100),
                num(pick(a.du_sign_flip_share, i), 1, 100),
            ]
        )
    return rows


def format_report(analyses: list[Analysis]) -> str:
    """Side-by-side table of every log (ratios against the first), then audits."""
    lines: list[str] = []
    for a in analyses:
        if a.truncated:
            lines.append(
                f"note: {a.path} is truncated ({a.truncation_reason}); "
                "read up to its last complete chunk"
            )
        if a.corrupt:
            lines.append(f"note: {a.path} is corrupt: {a.corruption}; the audit is incomplete")
        for topic, count in a.bad_messages.items():
            lines.append(f"note: {a.path}: {count} message(s) on {topic} do not decode; skipped")
    lines += _rms_table(
        analyses, "RMS of the velocity error per joint", "rad/s", "rms_velocity_error"
    )
    lines.append("")
    lines += _rms_table(
        analyses, "RMS of the position error per joint", "rad", "rms_position_error"
    )
    for a in analyses:
        lines.append("")
        invalid = f", {a.invalid_frames} of them not CAN frames" if a.invalid_frames else ""
        lines.append(
            f"limits audit of {a.path} (from {a.commands} command and "
            f"{a.statuses} status frames; {a.undecodable} undecodable{invalid})"
        )
        lines.append(f"  bus: {describe_bus(a.bus_interface, a.bus_channel, a.drives_simulated)}")
        if a.drives:
            lines.append(f"  drives: {a.drives}")
        lines += render(AUDIT_COLUMNS, _audit_rows(a), indent="  ")
        lines += _motion_rows(a)
        lines += [
            f"  {w}" for w in chatter_warnings(a.joints, a.du_at_limit_share, a.du_sign_flip_share)
        ]
        lines.append(f"  limit violations: {a.violations} -> {a.verdict}")
        if a.clock == "realtime":
            lines.append(
                "  (realtime: the applied torque's rate is audited while the drives are"
                " ENABLED; a stopping drive ramps on its own clock and reports a fault at"
                " once, which a held-up master reads periods late: the stop ramps are"
                " proven by `exo-hil conformance` (SM-QS-01))"
            )
        if a.verdict == "NO DATA":
            lines.append("  (no torque command frame in the log: nothing to audit)")
        elif a.verdict == "INCOMPLETE" and not a.corrupt:
            lines.append(
                "  (the log is truncated: the frames after its cut are lost, so it has not"
                " shown that the limits held to the end: no verdict)"
            )
        elif a.verdict == "INCOMPLETE":
            lines.append(
                "  (frames were lost to corruption: no verdict; a |Δu| taken across the"
                " gap need not be a real violation)"
            )

        def listed(values: list[int]) -> str:
            return ", ".join(str(v) for v in values) if values else NO_DATA

        lines.append(
            f"  drive clamps: {listed(a.drive_clamps)}   drive rejects: {listed(a.drive_rejects)}"
        )
        lines.append(f"  frames rejected by the master: {a.master_rejects}")
        if a.timing is not None:
            lines += [f"  {line}" for line in describe_timing(a.timing)]
        lines.append(f"  events ({len(a.events)}; t in s of the session):")
        times = a.event_times_s
        for k, e in enumerate(a.events[:40]):
            t = f"{times[k]:8.3f}" if k < len(times) else f"{NO_DATA:>8}"
            lines.append(f"    {t}  {e}")
        if len(a.events) > 40:
            lines.append(f"    … {len(a.events) - 40} more")
    return "\n".join(lines)


def _motion_rows(a: Analysis) -> list[str]:
    """The audit's range-of-motion and speed rows (from the statuses of enabled drives)."""
    lines = [
        f"  {'joint':<20} {'min q':>8} {'max q':>8} {'range of motion':>17} {'viol.':>6}"
        f" {'max|q̇|':>8} {'limit':>7} {'viol.':>6}"
    ]

    def num(value: float, width: int, digits: int) -> str:
        return f"{'-':>{width}}" if math.isnan(value) else f"{value:>{width}.{digits}f}"

    for au in a.audit:
        lo, hi = au.position_min_limit, au.position_max_limit
        window = "not checked" if lo is None or hi is None else f"[{lo:g}, {hi:g}]"
        lines.append(
            f"  {au.joint:<20} {num(au.min_position, 8, 3)} {num(au.max_position, 8, 3)}"
            f" {window:>17} {au.violations_range:>6d} {num(au.max_abs_velocity, 8, 3)}"
            f" {au.velocity_limit:>7.3f} {au.violations_speed:>6d}"
        )
    lines.append("  (q in rad, q̇ in rad/s, as the drives reported them while ENABLED)")
    return lines


def _no_verdict(analyses: list[Analysis]) -> str | None:
    """The one-line error for the logs whose audit gave no verdict, or None."""
    bad = [a for a in analyses if a.verdict in ("NO DATA", "INCOMPLETE")]
    if not bad:
        return None
    why = {
        "NO DATA": "no torque command frame to audit",
        "INCOMPLETE": "a corrupt log: frames lost",
    }
    return "limits audit without a verdict: " + "; ".join(
        f"{a.path}: {a.verdict} "
        f"({'a truncated log: frames lost' if a.truncated and not a.corrupt else why[a.verdict]})"
        for a in bad
    )


def _plot(analyses: list[Analysis], target: Path, given: bool) -> list[Path]:
    from exo_hil.report.plots import plot_all

    what = "--out" if given else "figures folder (set it with --out DIR, or --no-plots)"
    try:
        target.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise UsageError(
            f"{what} {target}: cannot create the folder: {err.strerror or err}"
        ) from err
    if not target.is_dir():
        raise UsageError(f"{what} {target}: is not a folder")
    # a figure overlays runs joint by joint: logs of other joints get figures of their
    # own, named after the first of them
    groups: dict[tuple[str, ...], list[Analysis]] = {}
    for a in analyses:
        groups.setdefault(tuple(a.joints), []).append(a)
    try:
        return [
            path
            for k, group in enumerate(groups.values())
            for path in plot_all(group, target, "" if k == 0 else f"{Path(group[0].path).stem}-")
        ]
    except OSError as err:
        where = err.filename or target
        raise UsageError(f"{what} {target}: cannot write {where}: {err.strerror or err}") from err


@click.command(
    "report",
    context_settings=HELP,
    epilog=(
        f"Exit codes: 0 every log PASSes its limits audit; {EXIT_FAIL} some log FAILs it (a "
        "limit exceeded in its recorded frames); 2 usage error (a log that cannot be "
        "read, an --out folder that cannot be written); "
        f"{EXIT_NO_VERDICT} the audit of some log has no verdict: "
        "NO DATA (the log has no torque command frame, e.g. the drives never answered) "
        "or INCOMPLETE (a truncated log, e.g. of a killed session, or a corrupt one: "
        "chunks were skipped; and no commanded |u| of the frames read is over its "
        "limit). The output is printed in full first."
    ),
)
@click.argument("logs", nargs=-1, required=True, type=click.Path(path_type=Path))
@click.option(
    "--out",
    "out_dir",
    type=click.Path(file_okay=False, path_type=Path),
    default=None,
    cls=ShownDefault,
    shown="<first log>.report/",
    help="Folder for the PNG figures.",
)
@click.option("--json", "as_json", is_flag=True, help="Print the analysis as JSON.")
@click.option("--no-plots", is_flag=True, help="Skip the figures.")
def command(logs: tuple[Path, ...], out_dir: Path | None, as_json: bool, no_plots: bool) -> None:
    """Per-joint RMS, limits audit, events and figures of one or more session logs.

    The verdict of each log's limits audit is PASS, FAIL, NO DATA (no torque command
    frame in the log) or INCOMPLETE (a truncated or corrupt log); see the exit codes below. In
    --json, numbers without a value (no samples) are null.
    """
    with gc_paused():  # UnreadableLogError (exit 2) for a path that is not a session log
        analyses = [analyze(read_for_report(p), keep_frames=False) for p in logs]
    figures: list[Path] = []
    if not no_plots:
        figures = _plot(analyses, out_dir or logs[0].with_suffix(".report"), out_dir is not None)
    no_verdict = _no_verdict(analyses)
    if as_json:
        click.echo(report_json(analyses, figures))
    else:
        click.echo(format_report(analyses))
        if figures:
            click.echo("")
            click.echo("figures:")
            for f in figures:
                click.echo(f"  {f}")
    failed = [a.path for a in analyses if a.verdict == "FAIL"]
    if failed:
        raise AuditFailure(f"limits audit FAILED (a limit exceeded): {', '.join(failed)}")
    if no_verdict is not None:
        raise NoVerdictError(no_verdict)
