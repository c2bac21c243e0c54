"""The series cut out of the record text equal the series decoded from JSON."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from exo_hil.config import load_config
from exo_hil.report.logfile import SessionLog, read_log
from exo_hil.report.series import Series, _fast_series, read_series
from exo_hil.runtime.recorder import SessionRecorder
from exo_hil.runtime.runner import RunOptions, run_session


def _same(a: Series, b: Series) -> None:
    for name in ("t_s", "q", "dq", "tau_applied", "q_ref", "dq_ref", "u_cmd"):
        x, y = getattr(a, name), getattr(b, name)
        assert x.shape == y.shape and np.array_equal(x, y, equal_nan=True), name
    assert sorted(a.psi_diag) == sorted(b.psi_diag)
    for key in a.psi_diag:
        assert np.array_equal(a.psi_diag[key], b.psi_diag[key], equal_nan=True), key


@pytest.fixture(scope="module", params=["diagonal", "full"])
def session_log(request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory) -> Path:
    cfg = load_config(
        "example1",
        overrides={"timing.duration_s": 0.3, "log.psi": request.param},
        environ={},
    )
    path = tmp_path_factory.mktemp("series") / "s.mcap"
    res = run_session(cfg, RunOptions(log_path=path, sim="inprocess"))
    assert res.reason == "completed"
    return path


def test_a_session_log_reads_the_same_both_ways(session_log: Path) -> None:
    log = read_log(session_log)
    fast = _fast_series(log, 3)
    assert fast is not None, "our own recorder's layout must take the fast path"
    assert len(fast.t_s) == 300 and set(fast.psi_diag) == {"psi1", "psi2"}
    _same(fast, read_series(read_log(session_log), 3, fast=False))


def _log(tmp_path: Path, efforts: list[list[float]], phase: str = "run") -> SessionLog:
    path = tmp_path / "h.mcap"
    rec = SessionRecorder(path, ["a", "b"], clock_ns=lambda: 5)
    for k, effort in enumerate(efforts):
        t = 1_000_000 * k
        rec.joint_state("/joint_states", t, [0.1 * k, 0.2], [1.0, -2.0], effort)
        rec.joint_state("/joint_targets", t, [0.1, 0.2], [1.5, -2.5], [3.0, 4.0])
        info = {"psi": [1.0 + k, 0.5, 0.25, 2.0 - k], "reset_psi": 0.0}
        rec.record("/controller", t, {"cycle": k, "phase": phase, "info": info})
    rec.close()
    return read_log(path)


def test_full_psi_matrices_give_their_diagonals(tmp_path: Path) -> None:
    log = _log(tmp_path, [[0.0, 1.0]] * 4)
    fast = _fast_series(log, 2)
    assert fast is not None
    assert fast.psi_diag["psi"].tolist() == [[1.0 + k, 2.0 - k] for k in range(4)]
    _same(fast, read_series(log, 2, fast=False))


def test_non_finite_numbers_read_the_same(tmp_path: Path) -> None:
    log = _log(tmp_path, [[float("nan"), 1.0], [float("inf"), -float("inf")]])
    fast = _fast_series(log, 2)
    assert fast is not None and np.isnan(fast.tau_applied[0, 0])
    _same(fast, read_series(log, 2, fast=False))


def test_records_of_another_layout_fall_back_to_json(tmp_path: Path) -> None:
    log = _log(tmp_path, [[0.0, 1.0]] * 3)
    raw = log.raw("/joint_states")
    raw[1] = (raw[1][0], raw[1][1].replace(b'"position":', b'"position": '))
    assert _fast_series(log, 2) is None
    _same(read_series(log, 2), read_series(log, 2, fast=False))


def test_an_array_of_the_wrong_length_falls_back(tmp_path: Path) -> None:
    log = _log(tmp_path, [[0.0, 1.0], [0.0, 1.0, 2.0]])
    assert _fast_series(log, 2) is None


def test_no_run_phase_gives_empty_series(tmp_path: Path) -> None:
    log = _log(tmp_path, [[0.0, 1.0]] * 2, phase="move")
    fast = _fast_series(log, 2)
    assert fast is not None and fast.q.shape == (0, 2) and fast.psi_diag == {}
    _same(fast, read_series(log, 2, fast=False))


def test_gc_paused_restores_the_collector_state() -> None:
    import gc

    from exo_hil.report.analysis import gc_paused

    assert gc.isenabled()
    with pytest.raises(RuntimeError), gc_paused():
        assert not gc.isenabled()
        raise RuntimeError("inside")
    assert gc.isenabled()
    gc.disable()
    try:
        with gc_paused():
            pass
        assert not gc.isenabled()  # it was off before: stays off
    finally:
        gc.enable()
