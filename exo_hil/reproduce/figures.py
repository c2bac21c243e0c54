"""Figures of the reproduction, in the style of the paper's Figures 2–6.

- :func:`paper_figure`: one run as the paper shows it: panels (a)… the desired and
  measured velocity of each joint, then the control inputs u and Δu of every joint
  with their limits (the paper's panel (d), or (f) for 5-DOF);
- :func:`rms_figure`: RMS of the velocity error per joint and controller, with the
  paper's Table 2 values where it has them;
- overlays of several runs come from :func:`exo_hil.report.plots.plot_all`
  (composed, relabelled with :func:`relabel`).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from exo_hil.report.analysis import Analysis
from exo_hil.report.plots import (
    RMS_WINDOW_S,
    band_alpha,
    colour,
    envelope,
    figure_layout,
    figure_legend,
    fixed_layout,
    line,
    new_figure,
    pyplot,
    rolling_rms,
    save,
    side_legend,
    window_samples,
)

_PANEL_H_IN = 1.7
_SIDE_IN = 1.2  # right margin: the legends of u and Δu, beside their panels


def _limits(ax: Any, limits: Sequence[float], peak: float) -> None:
    """The ± limit lines of every joint (one pair where the joints share a limit)."""
    for limit in sorted(set(limits)):
        for sign in (1, -1):
            ax.axhline(sign * limit, color="k", ls=":", lw=1.0)
    span = max(peak, *limits) * 1.15
    ax.set_ylim(-span, span)
    ax.grid(alpha=0.3)


def relabel(a: Analysis, label: str) -> Analysis:
    """A shallow copy of ``a`` whose legend label (``controller``) is ``label``."""
    return dataclasses.replace(a, controller=label)


def paper_figure(a: Analysis, title: str, path: Path) -> Path | None:
    """Velocity tracking per joint, then u and Δu of all joints with their limits.

    The legend of the velocity panels is the figure's, under the title; those of u and
    Δu (a colour per joint) are right of their panels: inside, they would hide the
    curves (the RMS of Δu runs along the limit when the rate limit binds)."""
    s = a.series
    if s is None or not len(s.t_s):
        return None
    n = len(a.joints)
    labels = ["$y_{d,i}$ desired", "$y_i$ measured (joint $i$ of the panel)"]
    layout = figure_layout(labels, n + 2, panel_h=_PANEL_H_IN, right=_SIDE_IN + 0.2)
    fig, grid = new_figure(title, layout, n + 2, fontsize=11)
    axes = [row[0] for row in grid]
    letters = [chr(ord("a") + k) for k in range(n + 2)]  # (a), (b), ... one per panel
    for i in range(n):
        ax = axes[i]
        ax.plot(*envelope(s.t_s, s.dq_ref[:, i]), "k--", lw=1.2)
        ax.plot(*envelope(s.t_s, s.dq[:, i]), color="tab:blue", lw=0.9)
        ax.set_ylabel(f"({letters[i]}) {a.joints[i]}\nrad/s", fontsize=8)
        ax.grid(alpha=0.3)
    figure_legend(fig, layout, [line("k", ls="--", lw=1.2), line("tab:blue", lw=0.9)], labels)
    du = np.diff(s.u_cmd, axis=0)
    # (d) u per joint with the amplitude limits
    ax = axes[n]
    for i in range(n):
        ax.plot(*envelope(s.t_s, s.u_cmd[:, i]), color=colour(i), lw=0.8, label=f"$u_{i + 1}$")
    _limits(
        ax, [j.u_limit for j in a.audit], float(np.max(np.abs(s.u_cmd))) if s.u_cmd.size else 0.0
    )
    ax.set_ylabel(f"({letters[n]}) u\nN·m", fontsize=8)
    side_legend(ax, title="u; limits ±U")
    # (e) Δu: raw (light) and its RMS over a sliding window (bold): when the QP's box
    # binds every sample, Δu alternates between ±Δu_max and the raw trace is a solid band
    ax = axes[n + 1]
    t = s.t_s[1:]
    window = window_samples(s.t_s)
    for i in range(n):
        ax.plot(*envelope(t, du[:, i]), color=colour(i), lw=0.4, alpha=band_alpha(n))
        rms = rolling_rms(du[:, i], window)
        ax.plot(*envelope(t, rms), color=colour(i), lw=1.4, label=f"$Δu_{i + 1}$")
    _limits(ax, [j.du_limit for j in a.audit], float(np.max(np.abs(du))) if du.size else 0.0)
    ax.set_ylabel(f"({letters[n + 1]}) Δu\nN·m/sample", fontsize=8)
    side_legend(ax, title=f"light: Δu\nbold: RMS, {RMS_WINDOW_S * 1e3:.0f} ms")
    axes[-1].set_xlabel("time (s)")
    return save(fig, path)


def rms_figure(
    joints: Sequence[str],
    ours: Mapping[str, Sequence[float]],
    paper: Mapping[str, Sequence[float]],
    title: str,
    path: Path,
) -> Path:
    """Grouped bars: RMS of the velocity error per joint, ours (solid) and the paper's
    (hatched), on a log scale (the runs span several decades)."""
    plt = pyplot()
    bars = [(f"{name} (ours)", vals, False) for name, vals in ours.items()]
    bars += [(f"{name} (paper)", vals, True) for name, vals in paper.items()]
    n = len(joints)
    width = 0.8 / max(len(bars), 1)
    fig, ax = plt.subplots(figsize=(9, 4.8))
    x = np.arange(n)
    colours = {name.split(" ")[0]: colour(k) for k, name in enumerate(ours)}
    for k, (label, vals, hatched) in enumerate(bars):
        bar_colour = colours.get(label.split(" ")[0], "tab:gray")
        values = [v if np.isfinite(v) and v > 0 else np.nan for v in vals[:n]]
        ax.bar(
            x + (k - (len(bars) - 1) / 2) * width,
            values,
            width,
            label=label,
            color="white" if hatched else bar_colour,
            edgecolor=bar_colour,
            hatch="//" if hatched else None,
        )
    ax.set_xticks(x, list(joints), fontsize=8)
    ax.set_yscale("log")
    ax.set_ylabel("RMS velocity error (rad/s)")
    ax.set_title(title, fontsize=10)
    ax.grid(alpha=0.3, axis="y", which="both")
    # below the axes: inside, it would hide the bars of the last joint
    ax.legend(fontsize=7, ncol=4, loc="upper center", bbox_to_anchor=(0.5, -0.08), frameon=False)
    fixed_layout(fig, top_in=0.4, bottom_in=0.35 + 0.17 * -(-len(bars) // 4))
    return save(fig, path)
