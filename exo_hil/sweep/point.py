"""One sweep point: a full lockstep in-process HIL session and its metric row.

:func:`run_point` runs it in the calling process. ``python -m exo_hil.sweep.point``
is a session server, a process of its own that a Dask worker keeps (see
:mod:`exo_hil.sweep.worker`): each job comes as one JSON line on stdin, its row goes
to stdout as one line starting with :data:`ROW_PREFIX` (or :data:`ERROR_PREFIX` and
the error, when the job itself is bad). It exits at the end of its input, and when
its parent is gone, so a worker that is killed leaves no session running.
"""

from __future__ import annotations

import json
import os
import sys
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np

#: the line of the server's stdout that carries a row ...
ROW_PREFIX = "EXOHIL-SWEEP-ROW "
#: ... or the error of a job that could not run
ERROR_PREFIX = "EXOHIL-SWEEP-ERROR "


def run_point(job: dict[str, Any]) -> dict[str, Any]:
    """Run the session of ``job`` (``config``, ``overrides``, ``metrics``, ``log_path``)
    in this process and return its metric row."""
    from exo_hil.config import load_config
    from exo_hil.config.loader import Overrides
    from exo_hil.runtime.runner import RunOptions, run_session
    from exo_hil.runtime.session import Session
    from exo_hil.sweep.metrics import session_row

    overrides = Overrides()
    for key, value in job["overrides"].items():
        overrides.set(key, value, origin="sweep spec")
    cfg = load_config(job["config"], overrides=overrides, environ={})
    log_path = Path(job["log_path"]) if job.get("log_path") else None
    if log_path is not None:
        log_path.parent.mkdir(parents=True, exist_ok=True)
    grabbed: dict[str, np.ndarray[Any, Any]] = {}

    def grab(session: Session) -> None:
        if len(session.log):
            grabbed["u_cmd"] = session.log.u_cmd.copy()

    start = time.perf_counter()
    cpu = time.process_time()
    result = run_session(cfg, RunOptions(log_path=log_path, sim="inprocess"), on_finish=grab)
    row = session_row(result, grabbed.get("u_cmd"), cfg.timing.period_s, job["metrics"])
    row["point_wall_s"] = time.perf_counter() - start
    # this process's CPU time in the session (all its threads): with point_wall_s it
    # tells a slow session from a machine whose cores are taken (tools/bench_sweep.py)
    row["point_cpu_s"] = time.process_time() - cpu
    row["log_path"] = str(log_path) if log_path is not None else None
    return row


def _exit_with_parent(parent: int) -> None:
    """Leave at once when the process that started this one is gone."""
    while True:
        time.sleep(0.5)
        if os.getppid() != parent:
            os._exit(3)


def main() -> None:
    """Entry point of the point's own process (see the module's docstring).

    After its first job the server freezes what the imports made
    (:func:`exo_hil.runtime.session.freeze_long_lived`): it lives as long as the server,
    and each session's full collection before its first cycle then walks only that
    session's objects, not the libraries' tens of thousands again for every point
    (tens of ms a point on this project's 2-core machine)."""
    threading.Thread(target=_exit_with_parent, args=(os.getppid(),), daemon=True).start()
    from exo_hil.runtime.session import freeze_long_lived

    out = sys.stdout
    sys.stdout = sys.stderr  # nothing else may write to the channel of the rows
    frozen = False
    for line in sys.stdin:
        if not line.strip():
            continue
        try:
            row = run_point(json.loads(line))
        except Exception as err:  # a bad job: say so, and serve the next one
            out.write(ERROR_PREFIX + json.dumps(f"{type(err).__name__}: {err}") + "\n")
        else:
            out.write(ROW_PREFIX + json.dumps(row) + "\n")
        out.flush()
        if not frozen:
            freeze_long_lived()
            frozen = True


if __name__ == "__main__":
    main()
