"""The whole reproduction: plan, run, analyse, plot, write ``report.json``/``report.md``."""

from __future__ import annotations

import concurrent.futures
import json
import logging
import multiprocessing
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from exo_hil.reproduce import figures
from exo_hil.reproduce.execute import RunOutcome, run_all
from exo_hil.reproduce.paper import EXAMPLES, TABLE2
from exo_hil.reproduce.plan import ABLATIONS, VARIANTS, plan_runs
from exo_hil.reproduce.summary import build_report, render_markdown

log = logging.getLogger(__name__)


def _label(o: RunOutcome) -> str:
    return f"{o.spec.controller} ({o.spec.variant})"


def write_figures(outcomes: Sequence[RunOutcome], fig_dir: Path, *, jobs: int = 1) -> list[Path]:
    """Every figure of the reproduction into ``fig_dir/exN/`` (``jobs`` processes)."""
    examples = sorted({o.spec.example for o in outcomes})
    groups = [[o for o in outcomes if o.spec.example == ex] for ex in examples]
    if jobs <= 1 or len(groups) <= 1:
        return [p for g in groups for p in _example_figures(g, fig_dir)]
    # matplotlib is single-threaded and a figure costs ~0.7 s: one process per example
    ctx = multiprocessing.get_context("spawn")
    with concurrent.futures.ProcessPoolExecutor(min(jobs, len(groups)), mp_context=ctx) as pool:
        done = pool.map(_example_figures, groups, [fig_dir] * len(groups))
        return [p for paths in done for p in paths]


def _example_figures(runs: Sequence[RunOutcome], fig_dir: Path) -> list[Path]:
    """The figures of one example's runs into ``fig_dir/exN/``."""
    from exo_hil.report.plots import plot_all

    paths: list[Path] = []
    for example in sorted({o.spec.example for o in runs}):
        ex = EXAMPLES[example]
        out = fig_dir / f"ex{example}"
        for o in runs:
            if o.spec.variant not in ("realistic", "ideal"):
                continue
            ref = ex.figures.get(o.spec.controller)
            title = (
                f"Example {example} ({ex.title}), {o.spec.variant} drives: "
                f"{o.spec.controller}" + (f" (cf. the paper's {ref})" if ref else "")
            )
            p = figures.paper_figure(o.analysis, title, out / f"{o.spec.key}.png")
            if p is not None:
                paths.append(p)
        for variant in ("realistic", "ideal"):
            group = [o for o in runs if o.spec.variant == variant]
            if not group:
                continue
            paths += plot_all([o.analysis for o in group], out, prefix=f"{variant}_controllers_")
            ours = {o.spec.controller: o.analysis.rms_velocity_error for o in group}
            paper = {k: v for k, v in TABLE2.items() if k in ours} if example == 2 else {}
            paths.append(
                figures.rms_figure(
                    group[0].analysis.joints,
                    ours,
                    paper,
                    f"Example {example}, {variant} drives: RMS of the velocity error",
                    out / f"{variant}_rms.png",
                )
            )
        abl = [o for o in runs if o.spec.variant in ABLATIONS]
        if abl:
            group = [o for o in runs if o.spec.controller == "mfacc" and o.spec.variant == "ideal"]
            group += abl
            group += [
                o for o in runs if o.spec.controller == "mfacc" and o.spec.variant == "realistic"
            ]
            paths.append(
                figures.rms_figure(
                    group[0].analysis.joints,
                    {o.spec.variant: o.analysis.rms_velocity_error for o in group},
                    {},
                    f"Example {example}, FFDL-MFACC: ideal drives plus one realistic ingredient",
                    out / "ablation_rms.png",
                )
            )
        mfacc = [
            o for o in runs if o.spec.controller == "mfacc" and o.spec.variant not in ABLATIONS
        ]
        if len(mfacc) > 1:
            relabelled = [figures.relabel(o.analysis, _label(o)) for o in mfacc]
            paths += plot_all(relabelled, out, prefix="mfacc_variants_")
    return paths


def reproduce(
    examples: Sequence[int],
    out_dir: Path,
    *,
    jobs: int = 2,
    variants: Sequence[str] = VARIANTS,
    duration_s: float | None = None,
    plots: bool = True,
    reuse: bool = False,
    on_done: Callable[[RunOutcome], None] | None = None,
) -> dict[str, Any]:
    """Run the reproduction into ``out_dir``; return the ``report.json`` dict.

    ``out_dir`` receives ``logs/<run>.mcap``, ``figures/exN/*.png``, ``report.json`` and
    ``report.md``. ``duration_s`` shortens every run (tests; the paper's is 20 s).
    ``reuse``: analyse the logs of an earlier reproduction of the same runs in
    ``out_dir`` instead of running them again (new figures and reports, same sessions).
    """
    start = time.perf_counter()
    out_dir.mkdir(parents=True, exist_ok=True)
    specs = plan_runs(examples, variants, duration_s=duration_s)
    outcomes = run_all(specs, out_dir / "logs", jobs=jobs, reuse=reuse, on_done=on_done)
    fig_paths = write_figures(outcomes, out_dir / "figures", jobs=jobs) if plots else []
    figs = [str(p.relative_to(out_dir)) for p in fig_paths]
    report = build_report(outcomes, wall_s=time.perf_counter() - start, jobs=jobs, figures=figs)
    (out_dir / "report.json").write_text(json.dumps(report, indent=2), encoding="utf-8")
    (out_dir / "report.md").write_text(render_markdown(report), encoding="utf-8")
    return report
