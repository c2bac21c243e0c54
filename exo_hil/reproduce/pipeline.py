"""The whole reproduction: plan, run, analyse, plot, write ``report.json``/``report.md``.

Runs and figures share one pool of ``jobs`` processes: the runs go in longest first
(so no long run starts last), each run's own figure is drawn by the worker that ran
it, and an example's overlay figures start as soon as its last run is analysed, while
the other examples' runs go on.
"""

from __future__ import annotations

import concurrent.futures
import contextlib
import logging
import multiprocessing
import os
import time
from collections import Counter
from collections.abc import Callable, Sequence
from functools import partial
from pathlib import Path
from typing import Any

from exo_hil.output import strict_json, write_whole
from exo_hil.report.analysis import gc_paused
from exo_hil.reproduce import figures
from exo_hil.reproduce.execute import RunOutcome, run_one
from exo_hil.reproduce.paper import EXAMPLES, TABLE2
from exo_hil.reproduce.plan import ABLATIONS, VARIANTS, RunSpec, plan_runs
from exo_hil.reproduce.summary import build_report, render_markdown

log = logging.getLogger(__name__)

#: the variants whose runs get a figure of their own (the paper's Figures 2-6)
_FIGURE_VARIANTS = ("realistic", "ideal")

FigureJob = Callable[[], list[Path]]


def _label(o: RunOutcome) -> str:
    return f"{o.spec.controller} ({o.spec.variant})"


def expected_cost(spec: RunSpec) -> float:
    """A run's cost relative to a 3-DOF FFDL-MFACC run, for longest-first scheduling
    (measured per cycle with tools/bench_reproduce.py: 5 joints ~1.15x, the ASMC
    regressor ~1.6x, PIQP ~1.2x, the envelope rows ~1.1x)."""
    cost = 1.15 if spec.example == 3 else 1.0
    cost *= {"asmc": 1.6}.get(spec.controller, 1.0)
    cost *= {"piqp": 1.2, "envelope": 1.1, "envelope-ideal": 1.1}.get(spec.variant, 1.0)
    return cost


def _run_task(
    spec: RunSpec, log_dir: Path, reuse: bool, fig_dir: Path | None, bank: bool
) -> RunOutcome:
    """One run (session and analysis), then its own figure when it has one."""
    out = run_one(spec, log_dir, reuse, bank=bank)
    if fig_dir is not None and spec.variant in _FIGURE_VARIANTS:
        ex = EXAMPLES[spec.example]
        ref = ex.figures.get(spec.controller)
        title = f"Example {spec.example} ({ex.title}), {spec.variant} drives: {spec.controller}" + (
            f" (cf. the paper's {ref})" if ref else ""
        )
        with gc_paused():  # matplotlib's artists are freed at the next collection
            path = figures.paper_figure(
                out.analysis, title, fig_dir / f"ex{spec.example}" / f"{spec.key}.png"
            )
        out.figures = [path] if path is not None else []
    return out


def _plot_all(analyses: list[Any], out: Path, prefix: str) -> list[Path]:
    from exo_hil.report.plots import plot_all

    with gc_paused():
        return plot_all(analyses, out, prefix=prefix)


def _rms(
    joints: list[str], ours: dict[str, Any], paper: dict[str, Any], title: str, path: Path
) -> list[Path]:
    return [figures.rms_figure(joints, ours, paper, title, path)]


def overlay_jobs(example: int, runs: Sequence[RunOutcome], fig_dir: Path) -> list[FigureJob]:
    """The figures of ``example`` that compare several of its runs, one job each."""
    jobs: list[FigureJob] = []
    out = fig_dir / f"ex{example}"
    for variant in _FIGURE_VARIANTS:
        group = [o for o in runs if o.spec.variant == variant]
        if not group:
            continue
        analyses = [o.analysis for o in group]
        jobs.append(partial(_plot_all, analyses, out, f"{variant}_controllers_"))
        ours = {o.spec.controller: o.analysis.rms_velocity_error for o in group}
        paper = {k: v for k, v in TABLE2.items() if k in ours} if example == 2 else {}
        title = f"Example {example}, {variant} drives: RMS of the velocity error"
        jobs.append(
            partial(_rms, group[0].analysis.joints, ours, paper, title, out / f"{variant}_rms.png")
        )
    abl = [o for o in runs if o.spec.variant in ABLATIONS]
    if abl:
        group = [o for o in runs if o.spec.controller == "mfacc" and o.spec.variant == "ideal"]
        group += abl
        group += [o for o in runs if o.spec.controller == "mfacc" and o.spec.variant == "realistic"]
        jobs.append(
            partial(
                _rms,
                group[0].analysis.joints,
                {o.spec.variant: o.analysis.rms_velocity_error for o in group},
                {},
                f"Example {example}, FFDL-MFACC: ideal drives plus one realistic ingredient",
                out / "ablation_rms.png",
            )
        )
    mfacc = [o for o in runs if o.spec.controller == "mfacc" and o.spec.variant not in ABLATIONS]
    if len(mfacc) > 1:
        relabelled = [figures.relabel(o.analysis, _label(o)) for o in mfacc]
        jobs.append(partial(_plot_all, relabelled, out, "mfacc_variants_"))
    return jobs


class _Inline(concurrent.futures.Executor):
    """An executor that runs each job at once, in this process (``jobs=1``)."""

    def submit(
        self, fn: Callable[..., Any], /, *args: Any, **kwargs: Any
    ) -> concurrent.futures.Future[Any]:
        fut: concurrent.futures.Future[Any] = concurrent.futures.Future()
        try:
            fut.set_result(fn(*args, **kwargs))
        except BaseException as err:  # handed to the caller through the future
            fut.set_exception(err)
        return fut


def _exit_with_parent(parent: int) -> None:
    """Worker initializer: end this worker when the reproduction's process is gone
    (killed without cleaning up), instead of running sessions nobody will read."""
    from exo_hil.runtime.process import watch_parent

    watch_parent(lambda: os._exit(130), parent=parent)


def _executor(jobs: int) -> concurrent.futures.Executor:
    if jobs <= 1:
        return _Inline()
    # spawn: workers start clean (no inherited bus, PyBullet client or threads)
    return concurrent.futures.ProcessPoolExecutor(
        jobs,
        mp_context=multiprocessing.get_context("spawn"),
        initializer=_exit_with_parent,
        initargs=(os.getpid(),),
    )


def _abandon(pool: concurrent.futures.Executor) -> None:
    """Stop at once: drop the queued jobs and end the running ones (an interrupt).
    The runs being made are lost; their logs stay truncated, without a result file,
    so ``--reuse`` runs them again."""
    # ProcessPoolExecutor's own table of workers (shutdown clears it: take it first)
    workers = dict(getattr(pool, "_processes", None) or {})
    pool.shutdown(wait=False, cancel_futures=True)
    for proc in list(workers.values()):
        with contextlib.suppress(Exception):
            # SIGKILL: a worker's session would take SIGTERM as a request for a safe
            # stop and carry on with the next job; its drives are virtual, in-process
            proc.kill()
    for proc in list(workers.values()):
        with contextlib.suppress(Exception):
            proc.join(5.0)


def run_and_plot(
    specs: Sequence[RunSpec],
    log_dir: Path,
    fig_dir: Path | None,
    *,
    jobs: int = 2,
    reuse: bool = False,
    on_done: Callable[[RunOutcome], None] | None = None,
    bank: bool = False,
) -> tuple[list[RunOutcome], list[Path]]:
    """Every run of ``specs`` and (unless ``fig_dir`` is None) every figure; the
    outcomes in spec order, the figure paths sorted."""
    outcomes: dict[str, RunOutcome] = {}
    paths: list[Path] = []
    left = Counter(s.example for s in specs)
    pool = _executor(jobs)
    try:
        pending: dict[concurrent.futures.Future[Any], str] = {}
        for spec in sorted(specs, key=expected_cost, reverse=True):
            pending[pool.submit(_run_task, spec, log_dir, reuse, fig_dir, bank)] = "run"
        while pending:
            done, _ = concurrent.futures.wait(
                pending, return_when=concurrent.futures.FIRST_COMPLETED
            )
            for fut in done:
                kind = pending.pop(fut)
                if kind == "figure":
                    paths += fut.result()
                    continue
                out: RunOutcome = fut.result()
                outcomes[out.spec.key] = out
                paths += out.figures
                if on_done is not None:
                    on_done(out)
                left[out.spec.example] -= 1
                if fig_dir is not None and left[out.spec.example] == 0:
                    runs = [outcomes[s.key] for s in specs if s.example == out.spec.example]
                    for job in overlay_jobs(out.spec.example, runs, fig_dir):
                        pending[pool.submit(job)] = "figure"
    except BaseException:  # Ctrl-C, SIGTERM, a failed job: no orphan keeps running
        _abandon(pool)
        raise
    pool.shutdown(wait=True)
    return [outcomes[s.key] for s in specs], sorted(paths)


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
    bank: bool = False,
) -> dict[str, Any]:
    """Run the reproduction into ``out_dir``; return the ``report.json`` dict.

    ``out_dir`` receives ``logs/<run>.mcap``, ``figures/exN/*.png``, ``report.json`` and
    ``report.md``. ``duration_s`` shortens every run (tests; the paper's is 20 s).
    ``reuse``: analyse the logs of an earlier reproduction of the same runs in
    ``out_dir`` instead of running them again (new figures and reports, same sessions).
    ``bank``: step the virtual drives as the compiled bank instead of scalar drives
    (the same report, bit for bit; measured 2.7 % slower for the whole reproduction,
    ``docs/performance.md``, so not the default).
    """
    start = time.perf_counter()
    out_dir.mkdir(parents=True, exist_ok=True)
    specs = plan_runs(examples, variants, duration_s=duration_s)
    fig_dir = out_dir / "figures" if plots else None
    outcomes, fig_paths = run_and_plot(
        specs, out_dir / "logs", fig_dir, jobs=jobs, reuse=reuse, on_done=on_done, bank=bank
    )
    figs = [str(p.relative_to(out_dir)) for p in fig_paths]
    report = build_report(outcomes, wall_s=time.perf_counter() - start, jobs=jobs, figures=figs)
    # written whole (a temporary file renamed), as standard JSON (no value: null)
    write_whole(out_dir / "report.json", strict_json(report).encode(), "report")
    write_whole(out_dir / "report.md", render_markdown(report).encode(), "report")
    return report
