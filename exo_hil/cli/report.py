"""``exo-hil report``: RMS tables, a limits audit and figures from session logs."""

from __future__ import annotations

import json
from pathlib import Path

import click

from exo_hil.report.analysis import Analysis, analyze, gc_paused
from exo_hil.report.logfile import read_log


def format_report(analyses: list[Analysis]) -> str:
    """Side-by-side table of every log (ratios against the first), then audits."""
    lines: list[str] = []
    base = analyses[0]
    names = [f"{a.controller}:{Path(a.path).stem[-24:]}" for a in analyses]
    for a in analyses:
        if a.truncated:
            lines.append(
                f"note: {a.path} is truncated ({a.truncation_reason}); "
                "read up to its last complete chunk"
            )
        for topic, count in a.bad_messages.items():
            lines.append(
                f"note: {a.path}: {count} message(s) on {topic} are not JSON objects; skipped"
            )
    lines.append(
        "RMS of the velocity error (rad/s) per joint"
        + (", ratio to the first log in brackets" if len(analyses) > 1 else "")
    )
    header = f"{'joint':<20}" + "".join(f" {n[:26]:>26}" for n in names)
    lines.append(header)
    for i, joint in enumerate(base.joints):
        row = f"{joint:<20}"
        for a in analyses:
            v = a.rms_velocity_error[i] if i < len(a.rms_velocity_error) else float("nan")
            ratio = v / base.rms_velocity_error[i] if base.rms_velocity_error[i] else float("nan")
            cell = f"{v:.5f}" + (f" ({ratio:.2f}×)" if len(analyses) > 1 else "")
            row += f" {cell:>26}"
        lines.append(row)
    lines.append("")
    lines.append("RMS of the position error (rad) per joint")
    for i, joint in enumerate(base.joints):
        row = f"{joint:<20}"
        for a in analyses:
            v = a.rms_position_error[i] if i < len(a.rms_position_error) else float("nan")
            row += f" {v:>26.5f}"
        lines.append(row)
    for a in analyses:
        lines.append("")
        lines.append(
            f"limits audit of {a.path} (from {a.commands} command and "
            f"{a.statuses} status frames; {a.undecodable} undecodable)"
        )
        lines.append(
            f"  {'joint':<20} {'max|u|':>8} {'limit':>7} {'max|Δu|':>8} {'limit':>7}"
            f" {'viol.':>6} {'applied max|u|':>15} {'max|Δu|':>8}"
        )
        for au in a.audit:
            lines.append(
                f"  {au.joint:<20} {au.max_abs_u:>8.3f} {au.u_limit:>7.3f} {au.max_abs_du:>8.4f}"
                f" {au.du_limit:>7.4f} {au.violations_u + au.violations_du:>6d}"
                f" {au.max_abs_applied:>15.3f} {au.max_abs_applied_du:>8.4f}"
            )
        verdict = "PASS" if a.violations == 0 else "FAIL"
        lines.append(f"  limit violations: {a.violations} -> {verdict}")
        if a.drive_clamps:
            lines.append(f"  drive clamps: {a.drive_clamps}   drive rejects: {a.drive_rejects}")
        lines.append(f"  frames rejected by the master: {a.master_rejects}")
        lines.append(f"  events ({len(a.events)}):")
        lines += [f"    - {e}" for e in a.events[:40]]
        if len(a.events) > 40:
            lines.append(f"    … {len(a.events) - 40} more")
    return "\n".join(lines)


@click.command("report")
@click.argument("logs", nargs=-1, required=True, type=click.Path(path_type=Path))
@click.option(
    "--out",
    "out_dir",
    type=click.Path(file_okay=False, path_type=Path),
    default=None,
    help="Folder for the PNG figures [<first log>.report/].",
)
@click.option("--json", "as_json", is_flag=True, help="Print the analysis as JSON.")
@click.option("--no-plots", is_flag=True, help="Skip the figures.")
def command(logs: tuple[Path, ...], out_dir: Path | None, as_json: bool, no_plots: bool) -> None:
    """Per-joint RMS, limits audit, events and figures of one or more session logs."""
    with gc_paused():
        analyses = [analyze(read_log(p)) for p in logs]
    figures: list[Path] = []
    if not no_plots:
        from exo_hil.report.plots import plot_all

        target = out_dir or logs[0].with_suffix(".report")
        figures = plot_all(analyses, target)
    if as_json:
        data = {"logs": [a.to_json() for a in analyses], "figures": [str(f) for f in figures]}
        click.echo(json.dumps(data, indent=2))
        return
    click.echo(format_report(analyses))
    if figures:
        click.echo("")
        click.echo("figures:")
        for f in figures:
            click.echo(f"  {f}")
