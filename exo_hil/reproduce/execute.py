"""Running one of the reproduction's sessions and analysing its log.

Each run is :func:`~exo_hil.runtime.runner.run_session` with ``sim="inprocess"`` (the
in-process loopback bus: drives and plant in the same process, deterministic
lockstep) writing its MCAP log; the log is then analysed with
:func:`~exo_hil.report.analysis.analyze`, so every number of the report comes from
the recorded frames and records, not from the controller's own bookkeeping.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from exo_hil.config import load_config
from exo_hil.config.schema import Config
from exo_hil.errors import SessionInterrupted
from exo_hil.report.analysis import Analysis, analyze, gc_paused, read_for_analysis
from exo_hil.reproduce.metrics import SetpointAudit, setpoint_audit
from exo_hil.reproduce.plan import RunSpec
from exo_hil.runtime.session import SessionResult

log = logging.getLogger(__name__)


@dataclass
class RunOutcome:
    """A finished run: its spec, the session's result and the analysis of its log."""

    spec: RunSpec
    config: Config
    result: SessionResult
    analysis: Analysis
    setpoints: SetpointAudit
    wall_s: float  #: session and analysis
    log_path: Path
    figures: list[Path] = field(default_factory=list)  #: drawn by the run's worker
    #: with ``reuse``: why the session was run again ("" when its log was reused)
    rerun_because: str = ""
    reused: bool = False


def spec_config(spec: RunSpec) -> Config:
    """The resolved configuration of ``spec`` (environment variables are ignored:
    the reproduction is the shipped configs plus the spec's overrides, nothing else)."""
    return load_config(spec.config, overrides=dict(spec.overrides), environ={})


def _spec_json(spec: RunSpec) -> dict[str, Any]:
    data: dict[str, Any] = json.loads(json.dumps(dataclasses.asdict(spec)))  # tuples -> lists
    return data


def _reusable(spec: RunSpec, path: Path, result_path: Path) -> SessionResult | str:
    """The stored result of an earlier run of the very same spec, or why there is none.

    An interrupted session (Ctrl-C, SIGTERM: exit 130) is not a result of its spec: it
    is run again. A safe stop (a drive fault, say) is one, and is reused."""
    if not path.is_file():
        return "no log of it"
    if not result_path.is_file():
        return "no result file next to its log (the session did not finish)"
    try:
        stored = json.loads(result_path.read_text(encoding="utf-8"))
        if stored.get("spec") != _spec_json(spec):
            return "its log is of other settings (another duration or config)"
        result = SessionResult(**stored["result"])
    except (OSError, ValueError, TypeError, KeyError) as err:
        return f"its result file is unreadable ({err})"
    if result.exit_code == SessionInterrupted.exit_code:
        return "its session was interrupted"
    return result


def run_one(
    spec: RunSpec, log_dir: Path, reuse: bool = False, *, bank: bool | None = None
) -> RunOutcome:
    """Run the session of ``spec`` into ``log_dir/<key>.mcap`` and analyse its log.

    The session's result goes next to the log (``<key>.result.json``); with ``reuse``,
    a log and result of the same spec already there are analysed instead of rerun.
    ``bank``: the drives as the compiled bank (True) or scalar drives (False; the same
    frames, bit for bit), None: the session's own choice (scalar in lockstep).
    """
    from exo_hil.runtime.runner import RunOptions, run_session

    start = time.perf_counter()
    cfg = spec_config(spec)
    path = log_dir / f"{spec.key}.mcap"
    result_path = log_dir / f"{spec.key}.result.json"
    log_dir.mkdir(parents=True, exist_ok=True)
    found = _reusable(spec, path, result_path) if reuse else ""
    if isinstance(found, SessionResult):
        result = found
    else:
        # the result file goes last: a log without one is known to be unfinished
        result_path.unlink(missing_ok=True)
        result = run_session(cfg, RunOptions(log_path=path, sim="inprocess", compiled_drives=bank))
        stored = {"spec": _spec_json(spec), "result": dataclasses.asdict(result)}
        result_path.write_text(json.dumps(stored, indent=1), encoding="utf-8")
    with gc_paused():
        session_log = read_for_analysis(path)
        analysis = analyze(session_log, timing=False)  # the paper's results only
        setpoints = setpoint_audit(session_log)
    outcome = RunOutcome(spec, cfg, result, analysis, setpoints, time.perf_counter() - start, path)
    outcome.reused = isinstance(found, SessionResult)
    outcome.rerun_because = found if isinstance(found, str) else ""
    return outcome
