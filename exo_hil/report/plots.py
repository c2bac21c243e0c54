"""PNG figures of a session, in the style of the paper's Figures 2–6.

- ``velocity.png``: desired vs measured joint velocity, one panel per joint (Fig. 2/4);
  the desired trace is drawn over the measured ones, so it stays visible under them;
- ``velocity_error.png``: velocity tracking error per joint (Fig. 3/5), with the RMS of
  every run per joint right of each panel;
- ``torque.png``: commanded torque, each panel's axis fitted to its joint's data; the
  amplitude limits drawn where they fit (within :data:`LIMIT_FITS` of the data) and
  named in the panel otherwise;
- ``torque_increment.png``: the torque rate |Δu|/T per sample (light) and its RMS over
  a 50 ms sliding window (bold), on an axis from 0 (an RMS has no sign), with the rate
  limit (Fig. 6);
- ``psi.png``: the diagonal of the estimated PPJM ψ̂ (when logged), Δy(k+1) ≈
  ψ̂₁ Δy(k) + ψ̂₂ Δu(k): one row per joint, one column per estimate; each axis spans at
  least ±:data:`PSI_MIN_HALF_SPAN` of its values, so a 0.3 % change stays a small step.
- ``timing.png``: the time of every cycle of the start move and the run (``/timing``),
  on a log axis (the usual cycle and a 30 ms stall both readable), against the period,
  and where a cycle's time went on average, part by part, next to the longest cycle's.

Several analyses can be overlaid, one colour each (the same in every figure), named
in a legend at figure level, under the title and above the first panel. A legend
would have a single entry (one run) is left out: the title names the run.

Layout is fixed in inches, computed before drawing: ``tight_layout`` would measure
every text first, which costs a third of a figure.
"""

from __future__ import annotations

import math
from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from exo_hil.log import timing as timing_channel
from exo_hil.report.analysis import Analysis, FloatArray
from exo_hil.report.series import Series

#: colours of the runs (or of the joints, in a one-run figure), in order
PALETTE = (
    "tab:blue",
    "tab:red",
    "tab:green",
    "tab:purple",
    "tab:orange",
    "tab:brown",
    "tab:pink",
    "tab:olive",
    "tab:cyan",
)
#: sliding window of the RMS drawn over the torque increments
RMS_WINDOW_S = 0.05
#: a limit line is drawn when it lies within this factor of the panel's largest |value|
LIMIT_FITS = 1.25
#: the ψ̂ axes span at least this fraction of their largest |value| either side
PSI_MIN_HALF_SPAN = 0.05

#: legend at figure level: at most this many columns
LEGEND_NCOL_MAX = 4
_LEGEND_FONT_PT = 8.0
_SIDE_FONT_PT = 7.0
_TITLE_TOP_IN = 0.12  # from the top edge of the figure to the top of the title
_TITLE_IN = 0.42  # the title and the gap under it
_LEGEND_ROW_IN = 0.19  # one row of the figure legend (8 pt text, 0.5 em spacing)
_LEGEND_PAD_IN = 0.12  # gap between the figure legend and the axes
_COL_TITLE_IN = 0.28  # column titles over the first row of axes
_LEFT_IN = 0.95
_RIGHT_IN = 0.2
_BOTTOM_IN = 0.5
_COL_GAP_IN = 1.0  # between columns of axes: room for the next column's labels
_AXES_W_IN = 7.85  # width of the axes of a one-column figure
_SIDE_IN = 1.05  # right margin holding a legend beside each panel
_PANEL_H_IN = 1.9
_DPI = 110


def colour(k: int) -> str:
    """The colour of run (or joint) ``k``."""
    return PALETTE[k % len(PALETTE)]


def rolling_rms(x: FloatArray, window: int) -> FloatArray:
    """RMS of ``x`` over the last ``window`` samples (fewer at the start)."""
    x = np.asarray(x, dtype=float)
    c = np.concatenate(([0.0], np.cumsum(x * x)))
    idx = np.arange(1, len(x) + 1)
    lo = np.maximum(idx - max(int(window), 1), 0)
    # round-off of the running sum can leave a tiny negative difference
    out: FloatArray = np.sqrt(np.maximum(c[idx] - c[lo], 0.0) / (idx - lo))
    return out


def band_alpha(lines: int) -> float:
    """Opacity of a raw Δu trace drawn light under its RMS, when ``lines`` of them
    overlap: they stay see-through together."""
    return 0.25 / math.sqrt(max(lines, 1))


def window_samples(t: FloatArray, window_s: float = RMS_WINDOW_S) -> int:
    """Samples in ``window_s`` at the median sample period of ``t`` (at least 1)."""
    dt = float(np.median(np.diff(t))) if len(t) > 1 else 0.0
    return max(1, round(window_s / max(dt, 1e-9)))


def run_labels(analyses: Sequence[Analysis]) -> list[str]:
    """A legend label per run, all different: the controller; where two runs share it,
    the log's file stem appended; where that still collides, the run's index."""
    labels = [a.controller or a.name or "run" for a in analyses]

    def colliding(ls: list[str]) -> set[str]:
        return {label for label, count in Counter(ls).items() if count > 1}

    twice = colliding(labels)
    labels = [
        f"{label} ({Path(a.path).stem})" if label in twice and a.path else label
        for label, a in zip(labels, analyses, strict=True)
    ]
    twice = colliding(labels)
    labels = [f"{label} #{k + 1}" if label in twice else label for k, label in enumerate(labels)]
    while twice := colliding(labels):  # only if a label already ended in "#k"
        labels = [f"{label}'" if label in twice else label for label in labels]
    return labels


@dataclass(frozen=True)
class FigureLayout:
    """Geometry of a figure, in inches, decided before anything is drawn."""

    width: float
    height: float
    top: float  #: margin above the first row of axes
    right: float
    ncol: int  #: columns of the figure legend
    rows: int  #: rows of the figure legend
    legend_top: float  #: from the top edge of the figure to the top of its legend


def _text_width_in(label: str, size_pt: float) -> float:
    """A generous estimate of the width of ``label`` (DejaVu Sans averages ~0.55 em a
    character; mathtext markup counts as text, so it only overestimates)."""
    return len(label) * 0.6 * size_pt / 72


def legend_columns(labels: Sequence[str], avail_in: float, size_pt: float = _LEGEND_FONT_PT) -> int:
    """Columns of a legend of ``labels`` that fit in ``avail_in`` (at most 4)."""
    if not labels:
        return 1
    # a column: handle (2 em), pad (0.8 em), text, spacing to the next (2 em)
    col = (4.8 * size_pt) / 72 + max(_text_width_in(label, size_pt) for label in labels)
    fit = int(avail_in // col) if col > 0 else LEGEND_NCOL_MAX
    return max(1, min(LEGEND_NCOL_MAX, len(labels), fit))


def figure_layout(
    legend_labels: Sequence[str],
    rows: int,
    *,
    cols: int = 1,
    axes_w: float = _AXES_W_IN,
    panel_h: float = _PANEL_H_IN,
    right: float = _RIGHT_IN,
    legend_title: bool = False,
    col_titles: bool = False,
) -> FigureLayout:
    """Size and margins of a figure of ``rows`` x ``cols`` panels with a figure-level
    legend of ``legend_labels`` under the title: the top margin grows with the
    legend's rows, so the legend never reaches the axes."""
    width = _LEFT_IN + cols * axes_w + (cols - 1) * _COL_GAP_IN + right
    ncol = legend_columns(legend_labels, width - 0.3)
    n_rows = -(-len(legend_labels) // ncol) + (1 if legend_title else 0) if legend_labels else 0
    legend_top = _TITLE_TOP_IN + _TITLE_IN
    top = legend_top + n_rows * _LEGEND_ROW_IN + (_LEGEND_PAD_IN if n_rows else 0.0)
    top += _COL_TITLE_IN if col_titles else 0.0
    height = top + rows * panel_h + _BOTTOM_IN
    return FigureLayout(width, height, top, right, ncol, n_rows, legend_top)


def fixed_layout(  # type: ignore[no-untyped-def]
    fig,
    *,
    top_in: float = 0.55,
    bottom_in: float = _BOTTOM_IN,
    right_in: float = _RIGHT_IN,
    left_in: float = _LEFT_IN,
    col_gap_in: float = _COL_GAP_IN,
) -> None:
    """Margins in inches, the same for every figure of a kind: room for the two-line
    joint labels on the left, the title (and legend) on top and the time axis below.
    ``tight_layout`` would measure every text first, which costs a third of a figure."""
    width, height = fig.get_size_inches()
    cols = fig.axes[0].get_gridspec().ncols if fig.axes else 1
    axes_w = max((width - left_in - right_in - (cols - 1) * col_gap_in) / cols, 1e-3)
    fig.subplots_adjust(
        left=left_in / width,
        right=1 - right_in / width,
        top=1 - top_in / height,
        bottom=bottom_in / height,
        hspace=0.18,
        wspace=col_gap_in / axes_w,
    )


def pyplot() -> Any:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def new_figure(
    title: str, layout: FigureLayout, rows: int, cols: int = 1, **kw: Any
) -> tuple[Any, list[list[Any]]]:
    """A figure of ``rows`` x ``cols`` panels (shared time axis) laid out by ``layout``."""
    plt = pyplot()
    fig, axes = plt.subplots(
        rows, cols, figsize=(layout.width, layout.height), sharex=True, squeeze=False
    )
    fig.suptitle(title, y=1 - _TITLE_TOP_IN / layout.height, va="top", **kw)
    fixed_layout(fig, top_in=layout.top, right_in=layout.right)
    return fig, [list(row) for row in axes]


def figure_legend(
    fig: Any, layout: FigureLayout, handles: Sequence[Any], labels: Sequence[str], **kw: Any
) -> Any:
    """The legend of the whole figure, under the title, centred over the axes."""
    left = _LEFT_IN / layout.width
    right = 1 - layout.right / layout.width
    return fig.legend(
        list(handles),
        list(labels),
        loc="upper center",
        bbox_to_anchor=((left + right) / 2, 1 - layout.legend_top / layout.height),
        ncol=layout.ncol,
        fontsize=_LEGEND_FONT_PT,
        title_fontsize=_LEGEND_FONT_PT,
        frameon=False,
        borderpad=0.0,
        borderaxespad=0.0,
        **kw,
    )


def side_legend(ax: Any, **kw: Any) -> Any:
    """A panel's legend outside its axes, on the right (in the reserved margin)."""
    return ax.legend(
        loc="upper left",
        bbox_to_anchor=(1.01, 1.0),
        borderaxespad=0.0,
        fontsize=_SIDE_FONT_PT,
        title_fontsize=_SIDE_FONT_PT,
        frameon=False,
        handlelength=1.5,
        **kw,
    )


def line(colour_: str, **kw: Any) -> Any:
    """A legend handle: a line that is drawn nowhere."""
    from matplotlib.lines import Line2D

    return Line2D([], [], color=colour_, **kw)


def _style(ax: Any, x_bins: int = 6) -> None:
    """Grid, and a few ticks: at most 5 intervals on y (a 1.9 in panel reads well
    with them), ``x_bins`` on the time axis. Every tick is a few artists to make and
    draw, on every panel: ticks are most of the time of a figure."""
    from matplotlib.ticker import MaxNLocator

    steps = [1, 2, 2.5, 5, 10]
    ax.yaxis.set_major_locator(MaxNLocator(nbins=5, steps=steps))
    ax.xaxis.set_major_locator(MaxNLocator(nbins=x_bins, steps=steps))
    ax.grid(alpha=0.3)


def save(fig: Any, path: Path) -> Path:
    """Write ``fig`` as a PNG to ``path`` (its folder created) and free it."""
    plt = pyplot()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=_DPI)
    plt.close(fig)
    return path


def envelope(t: FloatArray, y: FloatArray, points: int = 2000) -> tuple[FloatArray, FloatArray]:
    """``(t, y)`` thinned for drawing: each bucket of samples keeps its min and its max.

    A 20 s run has 20 000 samples per line, more than twenty per pixel column of a
    figure (the axes are ~850 px wide at 110 dpi); the min and max of 1000 buckets (in
    time order) give the same picture -- every peak, and so every limit violation,
    stays visible -- at a fraction of the cost.
    """
    n = len(y)
    if n <= points:
        return t, y
    size = -(-2 * n // points)  # samples per bucket, two kept per bucket
    m = n // size * size
    blocks = y[:m].reshape(-1, size)
    base = np.arange(0, m, size)
    lo = base + np.argmin(blocks, axis=1)
    hi = base + np.argmax(blocks, axis=1)
    idx = np.unique(np.concatenate([lo, hi, np.arange(m, n)]))  # sorted, no repeats
    return t[idx], y[idx]


def _psi_label(key: str) -> str:
    """``psi1`` -> ``$\\hat\\psi_{1}$``; other keys as they are."""
    sub = key[3:] if key.startswith("psi") else ""
    return f"$\\hat\\psi_{{{sub}}}$" if sub.isdigit() else key


def _ended_early(with_series: Sequence[Analysis]) -> list[bool]:
    """Per run: whether it ends (more than a sample) before the longest one."""
    ends = [float(a.series.t_s[-1]) if a.series is not None else 0.0 for a in with_series]
    s0 = with_series[0].series
    dt = float(np.median(np.diff(s0.t_s))) if s0 is not None and len(s0.t_s) > 1 else 0.0
    return [end < max(ends) - 1.5 * dt for end in ends]


def fit_to_data(
    ax: Any, lo: float, hi: float, limits: Sequence[float], unit: str, *, from_zero: bool = False
) -> list[float]:
    """Fit ``ax``'s y axis to data in [lo, hi]; return the limits that fit (drawn by the
    caller) and name those that do not in the panel ("limit ±10 N·m: off scale").

    Symmetric limits (±L) unless ``from_zero``: then the axis starts at 0 and a limit is
    the single line +L.
    """
    peak = max(abs(lo), abs(hi))
    fits = sorted({v for v in limits if v <= LIMIT_FITS * peak}) if peak > 0 else []
    off = sorted({v for v in limits if v not in fits})
    if fits:
        lo, hi = (0.0 if from_zero else min(lo, -fits[-1])), max(hi, fits[-1])
    elif from_zero:
        lo = 0.0
    pad = 0.08 * (hi - lo) if hi > lo else max(0.05 * peak, 1e-3)
    ax.set_ylim(0.0 if from_zero else lo - pad, hi + pad)
    if off:
        sign = "" if from_zero else "±"
        text = ", ".join(f"{sign}{v:g}" for v in off)
        # over the panel's top edge, in the gap between panels: never over the data
        ax.text(
            1.0,
            1.01,
            f"limit {text} {unit}: off scale",
            transform=ax.transAxes,
            ha="right",
            va="bottom",
            fontsize=_SIDE_FONT_PT,
        )
    return fits


def psi_limits(values: FloatArray) -> tuple[float, float]:
    """y limits of a ψ̂ panel: its values, spanning at least ±PSI_MIN_HALF_SPAN of them."""
    finite = values[np.isfinite(values)]
    if not finite.size:
        return -1.0, 1.0
    lo, hi = float(np.min(finite)), float(np.max(finite))
    mid, half = (lo + hi) / 2, (hi - lo) / 2 * 1.1
    half = max(half, PSI_MIN_HALF_SPAN * max(abs(lo), abs(hi)), 1e-6)
    return mid - half, mid + half


def _titled(title: str, labels: Sequence[str]) -> str:
    """The title, naming the run when there is one (and so no legend of runs)."""
    return f"{title}: {labels[0]}" if len(labels) == 1 else title


def plot_all(analyses: Sequence[Analysis], out_dir: Path, prefix: str = "") -> list[Path]:
    """Write every figure for ``analyses`` (overlaid) into ``out_dir``; return the paths."""
    out_dir.mkdir(parents=True, exist_ok=True)
    with_series = [a for a in analyses if a.series is not None and len(a.series.t_s)]
    timed = [a for a in analyses if a.timing is not None and a.timing_t_s is not None]
    if not with_series:
        # a session that stopped before its run still shows where its cycles went
        return [_timing_figure(timed, out_dir / f"{prefix}timing.png")] if timed else []
    series = [a.series for a in with_series if a.series is not None]
    n = len(with_series[0].joints)
    joints = with_series[0].joints
    labels = run_labels(with_series)
    run_handles = [line(colour(k), lw=1.4) for k in range(len(series))]
    paths = []
    # desired vs measured velocity; the end of a run that stopped early marked with x
    early = _ended_early(with_series)
    longest = max(series, key=lambda s: float(s.t_s[-1]))
    leg_h = [line("k", ls="--", lw=1.2), *run_handles]
    leg_l = ["desired", *labels]
    if any(early):
        leg_h.append(line("k", ls="none", marker="x", ms=6, mew=1.5))
        leg_l.append("end of a run that stopped early")
    layout = figure_layout(leg_l, n)
    fig, grid = new_figure("Joint velocity: desired vs measured", layout, n)
    axes = [row[0] for row in grid]
    for i, ax in enumerate(axes):
        # desired over the measured traces: where they coincide it must stay visible
        ax.plot(*envelope(longest.t_s, longest.dq_ref[:, i]), "k--", lw=1.2, zorder=4)
        for k, s in enumerate(series):
            ax.plot(*envelope(s.t_s, s.dq[:, i]), color=colour(k), lw=0.9, alpha=0.85)
            if early[k]:
                ax.plot(s.t_s[-1], s.dq[-1, i], "x", color=colour(k), ms=7, mew=1.8, zorder=5)
        ax.set_ylabel(f"{joints[i]}\nrad/s", fontsize=8)
        _style(ax)
    figure_legend(fig, layout, leg_h, leg_l)
    axes[-1].set_xlabel("time (s)")
    paths.append(save(fig, out_dir / f"{prefix}velocity.png"))
    # velocity error; the RMS of each run beside each panel
    many = len(series) > 1
    layout = figure_layout(labels if many else [], n, right=_SIDE_IN + _RIGHT_IN)
    fig, grid = new_figure(_titled("Velocity tracking error y_d − y", labels), layout, n)
    axes = [row[0] for row in grid]
    for i, ax in enumerate(axes):
        lines = []
        for k, s in enumerate(series):
            lines += ax.plot(*envelope(s.t_s, s.dq_ref[:, i] - s.dq[:, i]), color=colour(k), lw=0.8)
        rms = [a.rms_velocity_error[i] for a in with_series]
        if many:
            side_legend(ax, handles=lines, labels=[f"{v:.3g}" for v in rms], title="RMS (rad/s)")
        else:  # one value: a line of text, not a one-entry legend
            ax.text(
                1.01,
                1.0,
                f"RMS\n{rms[0]:.3g} rad/s",
                transform=ax.transAxes,
                ha="left",
                va="top",
                fontsize=_SIDE_FONT_PT,
            )
        ax.set_ylabel(f"{joints[i]}\nrad/s", fontsize=8)
        _style(ax)
    if many:
        figure_legend(fig, layout, run_handles, labels)
    axes[-1].set_xlabel("time (s)")
    paths.append(save(fig, out_dir / f"{prefix}velocity_error.png"))
    # torque: each axis fitted to its joint's data, the amplitude limits where they fit
    u_range = [
        (
            min(float(np.min(s.u_cmd[:, i])) for s in series),
            max(float(np.max(s.u_cmd[:, i])) for s in series),
        )
        for i in range(n)
    ]
    u_fits = [
        with_series[0].audit[i].u_limit <= LIMIT_FITS * max(abs(lo), abs(hi))
        for i, (lo, hi) in enumerate(u_range)
    ]
    leg_h, leg_l = list(run_handles), list(labels)
    if any(u_fits):
        leg_h.append(line("k", ls=":", lw=1.0))
        leg_l.append("limits ±U")
    shown = leg_l if len(leg_l) > 1 else []
    layout = figure_layout(shown, n)
    fig, grid = new_figure(
        _titled("Commanded torque u and the amplitude limits", labels), layout, n
    )
    axes = [row[0] for row in grid]
    for i, ax in enumerate(axes):
        for k, s in enumerate(series):
            ax.plot(*envelope(s.t_s, s.u_cmd[:, i]), color=colour(k), lw=0.8)
        lo, hi = u_range[i]
        for limit in fit_to_data(ax, lo, hi, [with_series[0].audit[i].u_limit], "N·m"):
            for sign in (1, -1):
                ax.axhline(sign * limit, color="k", ls=":", lw=1.0)
        ax.set_ylabel(f"{joints[i]}\nN·m", fontsize=8)
        _style(ax)
    if shown:
        figure_legend(fig, layout, leg_h, leg_l)
    axes[-1].set_xlabel("time (s)")
    paths.append(save(fig, out_dir / f"{prefix}torque.png"))
    # torque rate |Δu|/T: raw (light) and its sliding RMS (bold), both ≥ 0, on an axis
    # from 0: when the rate limit binds every sample the raw trace sits on the limit
    note = f"light: |Δu|/T per sample; bold: its RMS over {RMS_WINDOW_S * 1e3:.0f} ms"
    leg_h = [*run_handles, line("k", ls=":", lw=1.0)]
    leg_l = [*labels, "rate limit"]
    layout = figure_layout(leg_l, n, legend_title=True)
    fig, grid = new_figure(_titled("Torque rate |Δu|/T and the rate limit", labels), layout, n)
    axes = [row[0] for row in grid]
    per_s = [1.0 / a.period_s if a.period_s > 0 else 1.0 for a in with_series]
    rate = [np.abs(np.diff(s.u_cmd, axis=0)) * per_s[k] for k, s in enumerate(series)]
    windows = [window_samples(s.t_s) for s in series]
    alpha = band_alpha(len(series))
    unit = "N·m/s" if all(a.period_s > 0 for a in with_series) else "N·m/sample"
    for i, ax in enumerate(axes):
        peak = 0.0
        for k, s in enumerate(series):
            t = s.t_s[1:]
            ax.plot(*envelope(t, rate[k][:, i]), color=colour(k), lw=0.4, alpha=alpha)
            du_rms = rolling_rms(rate[k][:, i], windows[k])
            ax.plot(*envelope(t, du_rms), color=colour(k), lw=1.4, zorder=3)  # over every band
            peak = max(peak, float(np.max(rate[k][:, i])) if len(t) else 0.0)
        limit = with_series[0].audit[i].du_limit * per_s[0]
        for drawn in fit_to_data(ax, 0.0, peak, [limit], unit, from_zero=True):
            ax.axhline(drawn, color="k", ls=":", lw=1.0)
        ax.set_ylabel(f"{joints[i]}\n{unit}", fontsize=8)
        _style(ax)
    figure_legend(fig, layout, leg_h, leg_l, title=note)
    axes[-1].set_xlabel("time (s)")
    paths.append(save(fig, out_dir / f"{prefix}torque_increment.png"))
    # PPJM estimates: a row per joint, a column per estimate, a line per run
    psi_keys = sorted({key for s in series for key in s.psi_diag})
    if psi_keys:
        paths.append(_psi_figure(series, labels, joints, psi_keys, out_dir / f"{prefix}psi.png"))
    if timed:
        paths.append(_timing_figure(timed, out_dir / f"{prefix}timing.png"))
    return paths


def _timing_figure(timed: Sequence[Analysis], path: Path) -> Path:
    """Each cycle's time over the session, on a log axis, against the period; below,
    per run, the mean of each part a cycle and the longest cycle's parts (ms)."""
    from matplotlib.ticker import FuncFormatter, LogLocator, NullFormatter

    labels = run_labels(timed)
    handles = [line(colour(k), lw=1.4) for k in range(len(timed))]
    layout = figure_layout(labels if len(labels) > 1 else [], 2, right=_SIDE_IN + _RIGHT_IN)
    plt = pyplot()
    fig, (top, bottom) = plt.subplots(2, 1, figsize=(layout.width, layout.height))
    fig.suptitle(
        _titled("Cycle time, and where it went", labels),
        y=1 - _TITLE_TOP_IN / layout.height,
        va="top",
    )
    fixed_layout(fig, top_in=layout.top, right_in=layout.right)
    fig.subplots_adjust(hspace=0.45)
    periods = sorted({a.period_s for a in timed if a.period_s > 0})
    for k, a in enumerate(timed):
        if a.timing_series is None or a.timing_t_s is None:
            continue
        ms = np.maximum(a.timing_series.cycle_time_s * 1e3, 1e-3)  # a log axis: > 0
        top.plot(*envelope(a.timing_t_s, ms), color=colour(k), lw=0.7)
        longest = a.timing.longest if a.timing is not None else None
        if longest is not None:
            top.plot(longest.t_s, longest.cycle_s * 1e3, "v", color=colour(k), ms=6)
    for period in periods:
        top.axhline(period * 1e3, color="k", ls=":", lw=1.0)
    top.set_yscale("log")
    # 1, 2, 5 a decade, as plain numbers: the axis often spans less than a decade
    top.yaxis.set_major_locator(LogLocator(base=10.0, subs=(1.0, 2.0, 5.0)))
    top.yaxis.set_major_formatter(FuncFormatter(lambda v, _pos: f"{v:g}"))
    top.yaxis.set_minor_formatter(NullFormatter())
    top.set_ylabel("cycle\nms", fontsize=8)
    top.set_xlabel("time since the session's first record (s); ▼ the longest cycle", fontsize=8)
    top.grid(alpha=0.3, which="both")
    if periods:
        top.text(
            1.0,
            1.01,
            "dotted: the period",
            transform=top.transAxes,
            ha="right",
            va="bottom",
            fontsize=_SIDE_FONT_PT,
        )
    # the parts: a bar per run for the mean cycle and one for its longest, stacked in
    # the order they are spent; the tick labels in the run's colour
    bars, ends = [], []
    for k, a in enumerate(timed):
        t = a.timing
        if t is not None and t.mean_parts:
            bars += [(k, "mean", t.mean_parts), (k, "longest", t.longest.parts)]
            cpu = f", {t.longest.cpu_s * 1e3:.3g} on the processor" if t.longest.cpu_s else ""
            ends += [
                f"{sum(t.mean_parts.values()) * 1e3:.3g} ms",
                f"{t.longest.cycle_s * 1e3:.3g} ms{cpu}",
            ]
    y = np.arange(len(bars))[::-1]
    left = np.zeros(len(bars))
    for name, tint in timing_channel.PART_COLOURS.items():
        width = np.array([parts.get(name, 0.0) * 1e3 for _, _, parts in bars])
        bottom.barh(y, width, left=left, color=tint, height=0.6, label=name)
        left += width
    if bars:
        bottom.set_xscale("symlog", linthresh=1.0)
        bottom.xaxis.set_major_formatter(FuncFormatter(lambda v, _pos: f"{v:g}"))
        bottom.set_yticks(y, [which for _, which, _ in bars], fontsize=7)
        for tick, (k, _, _) in zip(bottom.get_yticklabels(), bars, strict=True):
            tick.set_color(colour(k))
        for row, end, text in zip(y, left, ends, strict=True):
            bottom.text(end, row, f" {text}", va="center", ha="left", fontsize=_SIDE_FONT_PT)
        bottom.set_xlim(0.0, float(np.max(left)) * 10.0)  # room for the texts
        side_legend(bottom, title="part")
        for period in periods:
            bottom.axvline(period * 1e3, color="k", ls=":", lw=1.0)
    else:
        bottom.text(0.5, 0.5, "no parts in these logs", transform=bottom.transAxes, ha="center")
        bottom.set_yticks([])
    bottom.set_xlabel("ms a cycle (linear to 1 ms, logarithmic beyond)", fontsize=8)
    bottom.grid(alpha=0.3, axis="x")
    if len(labels) > 1:
        figure_legend(fig, layout, handles, labels)
    return save(fig, path)


def _psi_figure(
    series: Sequence[Series], labels: list[str], joints: list[str], keys: list[str], path: Path
) -> Path:
    n, cols = len(joints), len(keys)
    shown = labels if len(labels) > 1 else []
    layout = figure_layout(
        shown, n, cols=cols, axes_w=_AXES_W_IN if cols == 1 else 4.2, col_titles=cols > 1
    )
    title = "Diagonal of the estimated PPJM ψ̂ in Δy(k+1) ≈ ψ̂₁ Δy(k) + ψ̂₂ Δu(k)"
    fig, grid = new_figure(_titled(title, labels), layout, n, cols)
    points = 2000 if cols == 1 else 1000  # ~2 samples a pixel column of the narrower axes
    for c, key in enumerate(keys):
        name = _psi_label(key)
        if cols > 1:  # as figure text: an axes title would be placed by measuring the axes
            box = grid[0][c].get_position()
            y = box.y1 + 0.06 / layout.height
            fig.text((box.x0 + box.x1) / 2, y, name, ha="center", va="bottom", fontsize=10)
        for i in range(n):
            ax = grid[i][c]
            drawn = []
            for k, s in enumerate(series):
                values = s.psi_diag.get(key)
                if values is None or values.ndim != 2 or i >= values.shape[1]:
                    continue
                ax.plot(*envelope(s.t_s, values[:, i], points), color=colour(k), lw=0.9)
                drawn.append(values[:, i])
            if drawn:
                ax.set_ylim(*psi_limits(np.concatenate(drawn)))
            ax.ticklabel_format(axis="y", useOffset=False)
            ax.set_ylabel(joints[i] if cols > 1 else f"{joints[i]}\n{name}", fontsize=8)
            ax.tick_params(axis="y", labelsize=8)
            _style(ax, x_bins=4 if cols > 1 else 6)
        grid[-1][c].set_xlabel("time (s)")
    if shown:
        figure_legend(fig, layout, [line(colour(k), lw=1.4) for k in range(len(series))], labels)
    return save(fig, path)
