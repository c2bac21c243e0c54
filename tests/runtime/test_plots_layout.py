"""Layout of the report figures: legends off the data, unique run labels, ψ̂ grid."""

from __future__ import annotations

import dataclasses
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
import pytest

from exo_hil.report import plots
from exo_hil.report.analysis import Analysis, JointAudit
from exo_hil.report.series import Series
from exo_hil.reproduce import figures

JOINTS = ["shoulder_flexion", "shoulder_abduction", "elbow_flexion"]


def _analysis(
    controller: str,
    path: str,
    *,
    samples: int = 3000,
    seed: int = 0,
    psi: bool = True,
    joints: tuple[str, ...] = JOINTS,
) -> Analysis:
    rng = np.random.default_rng(seed)
    n = len(joints)
    t = np.arange(samples) * 1e-3
    dq_ref = np.sin(np.outer(t, np.arange(1, n + 1)))
    dq = dq_ref + 0.02 * rng.standard_normal((samples, n))
    u = np.cumsum(rng.choice([-0.02, 0.02], size=(samples, n)), axis=0)
    psi_diag = (
        {"psi1": 1 - 0.1 * rng.random((samples, n)), "psi2": 1 + t[:, None] * np.ones(n)}
        if psi
        else {}
    )
    series = Series(t, dq, dq, u, dq_ref, dq_ref, u, psi_diag)
    audit = [
        JointAudit(j, k + 1, 1.0, 0.02, 10.0, 0.02, 0, 0, 1.0, 0.02) for k, j in enumerate(joints)
    ]
    rms = np.sqrt(np.mean((dq_ref - dq) ** 2, axis=0)).tolist()
    return Analysis(
        name="example",
        path=path,
        truncated=False,
        truncation_reason="",
        controller=controller,
        joints=list(joints),
        samples=samples,
        rms_velocity_error=rms,
        rms_position_error=rms,
        audit=audit,
        frames=0,
        commands=0,
        statuses=0,
        undecodable=0,
        drive_clamps=[],
        drive_rejects=[],
        master_rejects=0,
        events=[],
        series=series,
        period_s=1e-3,
    )


@pytest.fixture
def kept_figures(monkeypatch: pytest.MonkeyPatch) -> Iterator[list[Any]]:
    """The figures the code under test closes, kept open for inspection."""
    kept: list[Any] = []
    close = plt.close
    monkeypatch.setattr(plt, "close", kept.append)
    yield kept
    for fig in kept:
        close(fig)


def _overlap(a: Any, b: Any) -> bool:
    return a.x0 < b.x1 and b.x0 < a.x1 and a.y0 < b.y1 and b.y0 < a.y1


def _check_legends(fig: Any) -> None:
    """No legend (figure-level or beside a panel) overlaps any axes, none leaves the
    figure, and the figure legend stays under the title."""
    fig.canvas.draw()
    renderer = fig.canvas.get_renderer()
    width, height = fig.bbox.width, fig.bbox.height
    boxes = [ax.get_window_extent(renderer) for ax in fig.axes]
    legends = list(fig.legends) + [ax.get_legend() for ax in fig.axes if ax.get_legend()]
    for legend in legends:
        assert len(legend.get_texts()) >= 2, "a legend of a single entry"
        lb = legend.get_window_extent(renderer)
        assert lb.x0 >= 0 and lb.x1 <= width and lb.y0 >= 0 and lb.y1 <= height, lb
        for box in boxes:
            assert not _overlap(lb, box), (legend, lb, box)
    title = fig._suptitle.get_window_extent(renderer)
    for legend in fig.legends:
        assert not _overlap(legend.get_window_extent(renderer), title)


def test_run_labels_are_unique() -> None:
    runs = [
        _analysis("mfacc", "/logs/a.mcap"),
        _analysis("mfac", "/logs/b.mcap"),
        _analysis("mfacc", "/logs/c.mcap"),
        _analysis("mfacc", "/other/c.mcap"),
    ]
    labels = plots.run_labels(runs)
    assert labels == ["mfacc (a)", "mfac", "mfacc (c) #3", "mfacc (c) #4"]
    assert plots.run_labels(runs[:2]) == ["mfacc", "mfac"]  # nothing to tell apart
    relabelled = [figures.relabel(a, f"mfacc ({v})") for a, v in zip(runs, "wxyz", strict=True)]
    assert plots.run_labels(relabelled) == [a.controller for a in relabelled]


def test_rolling_rms_matches_a_direct_computation() -> None:
    x = np.random.default_rng(3).standard_normal(500)
    for window in (1, 7, 50, 600):
        direct = [np.sqrt(np.mean(x[max(0, k - window + 1) : k + 1] ** 2)) for k in range(len(x))]
        np.testing.assert_allclose(plots.rolling_rms(x, window), direct, rtol=1e-9, atol=1e-12)
    assert plots.window_samples(np.arange(100) * 1e-3) == 50  # 50 ms at 1 kHz


def test_the_figure_legend_grows_the_top_margin_by_its_rows() -> None:
    one = plots.figure_layout(["mfacc"], 5)
    nine = plots.figure_layout([f"mfacc (v{k})" for k in range(9)], 5)
    assert one.rows == 1 and nine.ncol == plots.LEGEND_NCOL_MAX and nine.rows == 3
    assert nine.top - one.top == pytest.approx(2 * plots._LEGEND_ROW_IN)  # two more rows
    assert nine.height - nine.top == pytest.approx(one.height - one.top)  # same panels
    wide = plots.figure_layout(["a controller with a very long label " * 2] * 4, 5)
    assert wide.ncol == 1 and wide.rows == 4


@pytest.mark.parametrize("runs", [1, 3, 7])
def test_overlay_figures_keep_legends_off_the_axes(
    runs: int, tmp_path: Path, kept_figures: list[Any]
) -> None:
    analyses = [
        _analysis("mfacc", f"/logs/run-{k}-with-a-long-file-name.mcap", seed=k) for k in range(runs)
    ]
    if runs > 1:
        analyses[1] = _analysis("mfac", "/logs/b.mcap", samples=1800, seed=9)  # stopped early
    paths = plots.plot_all(analyses, tmp_path)
    names = ["velocity", "velocity_error", "torque", "torque_increment", "psi"]
    assert [p.name for p in paths] == [f"{name}.png" for name in names]
    assert all(p.stat().st_size > 0 for p in paths)
    assert len(kept_figures) == len(names)
    by_name = dict(zip(names, kept_figures, strict=True))
    for fig in kept_figures:
        _check_legends(fig)
    # every run named once: in the figure legend of each figure, or, for a single
    # run, in the title of a figure whose only legend entry it would be
    labels = plots.run_labels(analyses)
    assert len(set(labels)) == runs
    for fig in kept_figures:
        texts = [t.get_text() for legend in fig.legends for t in legend.get_texts()]
        title = fig._suptitle.get_text()
        assert all(label in texts or title.endswith(f": {label}") for label in labels)
    # the RMS per run per joint, beside each panel of the velocity error
    for i, ax in enumerate(by_name["velocity_error"].axes):
        rms = [f"{a.rms_velocity_error[i]:.3g}" for a in analyses]
        if runs > 1:
            assert [t.get_text() for t in ax.get_legend().get_texts()] == rms
        else:
            assert [t.get_text() for t in ax.texts] == [f"RMS\n{rms[0]} rad/s"]
    # the desired velocity is drawn over the measured ones
    for ax in by_name["velocity"].axes:
        desired = [ln for ln in ax.get_lines() if ln.get_linestyle() == "--"]
        measured = [ln for ln in ax.get_lines() if ln.get_linestyle() == "-"]
        assert len(desired) == 1 and measured
        assert all(desired[0].get_zorder() > m.get_zorder() for m in measured)
    # |Δu|/T and its RMS are magnitudes: an axis from 0, no negative line
    for ax in by_name["torque_increment"].axes:
        assert ax.get_ylim()[0] == 0.0
        assert all(np.min(ln.get_ydata()) >= 0 for ln in ax.get_lines())
    # Δu: the legend says what the light and bold lines are
    assert "RMS" in by_name["torque_increment"].legends[0].get_title().get_text()
    # the run that stopped early has its end marked on every velocity panel
    for ax in by_name["velocity"].axes:
        marks = [ln for ln in ax.get_lines() if ln.get_marker() == "x"]
        assert len(marks) == (1 if runs > 1 else 0)
        if marks:
            assert marks[0].get_xdata()[0] == pytest.approx(1.799)


def test_psi_is_a_grid_of_joints_by_estimates(tmp_path: Path, kept_figures: list[Any]) -> None:
    analyses = [
        _analysis("mfacc", "/logs/a.mcap"),
        _analysis("asmc", "/logs/b.mcap", psi=False),  # no ψ̂: keeps its colour, no line
        _analysis("mfac", "/logs/c.mcap", seed=2),
    ]
    plots.plot_all(analyses, tmp_path)
    fig = kept_figures[-1]
    gs = fig.axes[0].get_gridspec()
    assert (gs.nrows, gs.ncols) == (len(JOINTS), 2) and len(fig.axes) == len(JOINTS) * 2
    colours = [plots.colour(0), plots.colour(2)]
    for ax in fig.axes:
        assert ax.get_yscale() == "linear"
        assert [ln.get_color() for ln in ax.get_lines()] == colours
    texts = [t.get_text() for t in fig.texts]
    assert r"$\hat\psi_{1}$" in texts and r"$\hat\psi_{2}$" in texts
    assert {ax.get_ylabel() for ax in fig.axes} == set(JOINTS)


def test_paper_figure_legends_stay_off_the_panels(tmp_path: Path, kept_figures: list[Any]) -> None:
    a = _analysis("mfacc", "/logs/a.mcap")
    path = figures.paper_figure(a, "Example 2, realistic drives: mfacc", tmp_path / "f.png")
    assert path is not None and path.stat().st_size > 0
    (fig,) = kept_figures
    _check_legends(fig)
    assert len(fig.axes) == len(JOINTS) + 2


def test_paper_figure_of_eight_joints_with_their_own_limits(
    tmp_path: Path, kept_figures: list[Any]
) -> None:
    """The config allows 8 joints: panels (a)..(j), and each joint's limits drawn where
    they fit the data (in N·m and N·m/s), named over the panel where they do not."""
    a = _analysis("mfacc", "eight.mcap", joints=tuple(f"j{k}" for k in range(1, 9)))
    assert a.series is not None
    peak = float(np.max(np.abs(a.series.u_cmd)))
    for k in range(7):
        a.audit[k] = dataclasses.replace(a.audit[k], u_limit=round(1.1 * peak, 3))
    a.audit[7] = dataclasses.replace(a.audit[7], u_limit=10.0, du_limit=0.01)
    assert figures.paper_figure(a, "eight joints", tmp_path / "eight.png") is not None
    (fig,) = kept_figures
    axes = fig.axes
    assert axes[9].get_ylabel() == "(j) |Δu|/T\nN·m/s"
    u_lines = {abs(ln.get_ydata()[0]) for ln in axes[8].lines if ln.get_linestyle() == ":"}
    du_lines = {ln.get_ydata()[0] for ln in axes[9].lines if ln.get_linestyle() == ":"}
    assert u_lines == {round(1.1 * peak, 3)} and du_lines == {10.0, 20.0}
    assert [t.get_text() for t in axes[8].texts] == ["limit ±10 N·m: off scale"]
    assert axes[9].get_ylim()[0] == 0.0


def test_torque_axes_fit_the_data_and_name_the_limits_off_scale(
    tmp_path: Path, kept_figures: list[Any]
) -> None:
    a = _analysis("mfacc", "/logs/a.mcap")
    u = a.series.u_cmd if a.series is not None else np.zeros((1, 3))
    peak = np.max(np.abs(u), axis=0)
    # joint 1's limit just above its data: drawn; joints 2 and 3 at 10 N·m: off scale
    a.audit[0] = dataclasses.replace(a.audit[0], u_limit=float(peak[0]) * 1.1)
    plots.plot_all([a], tmp_path)
    torque = kept_figures[2]
    for i, ax in enumerate(torque.axes):
        lo, hi = ax.get_ylim()
        dotted = sorted(ln.get_ydata()[0] for ln in ax.get_lines() if ln.get_linestyle() == ":")
        named = [t.get_text() for t in ax.texts]
        if i == 0:
            limit = a.audit[0].u_limit
            assert dotted == pytest.approx([-limit, limit]) and not named
            assert lo <= -limit and hi >= limit
        else:
            assert dotted == [] and named == ["limit ±10 N·m: off scale"]
            assert hi - lo < 1.5 * 2 * peak[i]  # fitted to the data, not to ±10 N·m


def test_a_small_change_of_psi_stays_a_small_step(tmp_path: Path, kept_figures: list[Any]) -> None:
    a = _analysis("mfacc", "/logs/a.mcap", psi=False)
    assert a.series is not None
    t = a.series.t_s
    step = np.where(t < 1.0, 1.0, 0.997)[:, None] * np.ones(len(JOINTS))  # a 0.3 % change
    a.series.psi_diag["psi1"] = step
    plots.plot_all([a], tmp_path)
    psi = kept_figures[-1]
    assert "Δy(k+1) ≈ ψ̂₁ Δy(k) + ψ̂₂ Δu(k)" in psi._suptitle.get_text()
    for ax in psi.axes:
        lo, hi = ax.get_ylim()
        assert hi - lo >= 2 * plots.PSI_MIN_HALF_SPAN * 0.999  # not 0.003 blown up to full


def test_logs_of_other_joints_line_up_by_joint_and_get_figures_of_their_own(
    tmp_path: Path,
) -> None:
    from exo_hil.cli.report import _plot, format_report

    three = _analysis("mfacc", "/logs/three.mcap")
    two = _analysis("asmc", "/logs/two.mcap", joints=("elbow_flexion", "wrist_flexion"), seed=3)
    table = format_report([three, two]).split("\n\n")[0].splitlines()
    rows = {line.split()[0]: line.split()[1:] for line in table[4:]}
    assert list(rows) == [*JOINTS, "wrist_flexion"]  # the first log's joints, then new ones
    assert rows["shoulder_flexion"][-1] == "n/a"
    assert rows["elbow_flexion"][-2] == f"{two.rms_velocity_error[0]:.5f}"  # its own, by name
    assert rows["wrist_flexion"][0] == "n/a"
    paths = _plot([three, two], tmp_path, True)
    names = ["velocity", "velocity_error", "torque", "torque_increment", "psi"]
    assert [p.name for p in paths] == [f"{n}.png" for n in names] + [f"two-{n}.png" for n in names]


def test_the_timing_figure_marks_the_longest_cycle_and_keeps_legends_off(
    tmp_path: Path, kept_figures: list[Any]
) -> None:
    from exo_hil.log.timing import TimingSeries
    from exo_hil.report.timing import cycle_timing

    analyses = []
    for k, stall in enumerate((0.030, 0.004)):
        n = 2000
        read, control, slot, log = (np.full(n, v) for v in (1e-4, 2e-4, 6e-4, 1e-4))
        slot[1500 - k] += stall
        cycle = read + control + slot + log
        series = TimingSeries(
            np.arange(n, dtype=np.int64) * 1_000_000, np.arange(n, dtype=np.int64),
            ["run"] * n, cycle, np.zeros(n), np.zeros(n, dtype=np.int64),
            read, control, slot, log, np.full(n, 4e-4),
        )  # fmt: skip
        a = dataclasses.replace(
            _analysis(f"law{k}", f"/logs/{k}.mcap", seed=k),
            clock="realtime",
            timing=cycle_timing(series, clock="realtime", period_s=1e-3, t0_ns=0),
            timing_series=series,
            timing_t_s=series.t_ns * 1e-9,
        )
        analyses.append(a)
    paths = plots.plot_all(analyses, tmp_path)
    assert paths[-1].name == "timing.png"
    fig = kept_figures[-1]
    _check_legends(fig)
    top, bottom = fig.axes
    assert top.get_yscale() == "log"
    marks = [ln for ln in top.get_lines() if ln.get_marker() == "v"]
    assert [(m.get_xdata()[0], m.get_ydata()[0]) for m in marks] == [
        pytest.approx((1.5, 31.0)),
        pytest.approx((1.499, 5.0)),
    ]
    assert [t.get_text() for t in bottom.get_legend().get_texts()] == [
        "read", "control", "slot", "log",
    ]  # fmt: skip
    # each bar's total at its end: the mean cycle, the longest and its processor time
    ends = [t.get_text() for t in bottom.texts]
    assert ends == [
        " 1.02 ms",
        " 31 ms, 0.4 on the processor",
        " 1 ms",
        " 5 ms, 0.4 on the processor",
    ]


def test_a_session_stopped_before_its_run_still_gets_its_timing_figure(tmp_path: Path) -> None:
    from exo_hil.log.timing import TimingSeries
    from exo_hil.report.timing import cycle_timing

    n = 50  # a start move that ended on a watchdog: no run-phase sample
    parts = [np.full(n, 2e-4) for _ in range(4)]
    series = TimingSeries(
        np.arange(n, dtype=np.int64) * 1_000_000, np.arange(n, dtype=np.int64), ["move"] * n,
        sum(parts), np.zeros(n), np.zeros(n, dtype=np.int64), *parts, np.zeros(n),
    )  # fmt: skip
    empty = Series(*(np.zeros((0, 3)) for _ in range(7)))
    a = dataclasses.replace(
        _analysis("mfacc", "/logs/stopped.mcap"),
        series=empty,
        timing=cycle_timing(series, clock="realtime", period_s=1e-3, t0_ns=0),
        timing_series=series,
        timing_t_s=series.t_ns * 1e-9,
    )
    assert [p.name for p in plots.plot_all([a], tmp_path)] == ["timing.png"]
    assert plots.plot_all([dataclasses.replace(a, timing=None)], tmp_path) == []
