"""The session's per-cycle log: rows of arrays reserved before the loop, so that a
realtime loop allocates nothing for it (under ``mlockall`` every new megabyte of the
allocator is populated at once: a 1.3-1.6 ms cycle)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from exo_hil.config import load_config
from exo_hil.runtime.runner import RunOptions, run_session
from exo_hil.runtime.session import Session
from exo_hil.runtime.session_result import CycleLog


@settings(max_examples=40, deadline=None)
@given(
    n=st.integers(1, 8),
    reserve=st.integers(0, 300),
    rows=st.integers(0, 2500),
    seed=st.integers(0, 2**16),
)
def test_the_columns_are_the_rows_appended(n: int, reserve: int, rows: int, seed: int) -> None:
    """Whatever was reserved (less than the rows: the arrays grow, keeping the rows),
    each column is the stack of what was appended, in order."""
    rng = np.random.default_rng(seed)
    log = CycleLog(n)
    log.reserve(reserve)
    data = rng.standard_normal((rows, 6, n))
    times = rng.standard_normal(rows)
    for k in range(rows):
        log.append(float(times[k]), *data[k])
    assert len(log) == rows
    assert np.array_equal(log.t_s, times)
    columns = (log.q, log.dq, log.q_ref, log.dq_ref, log.u_cmd, log.u_applied)
    for i, column in enumerate(columns):
        assert column.shape == (rows, n)
        assert np.array_equal(column, data[:, i, :])


def test_a_row_is_a_copy_of_the_arrays_given() -> None:
    log = CycleLog(2)
    q = np.array([1.0, 2.0])
    log.append(0.0, q, q, q, q, q, q)
    q[0] = 9.0  # the caller's array changes afterwards
    assert log.q.tolist() == [[1.0, 2.0]]


def test_a_session_reserves_its_run_once_before_the_loop(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """One reserve, of the run's cycles, and no growth inside the loop."""
    calls: list[tuple[int, int]] = []
    reserve = CycleLog.reserve

    def spy(self: CycleLog, cycles: int) -> None:
        calls.append((cycles, len(self)))
        reserve(self, cycles)

    monkeypatch.setattr(CycleLog, "reserve", spy)
    kept: list[np.ndarray] = []

    def finish(session: Session) -> None:
        kept.append(session.log.u_cmd.copy())

    cfg = load_config(None, overrides={"timing.duration_s": 0.3}, environ={})
    result = run_session(
        cfg, RunOptions(log_path=tmp_path / "s.mcap", sim="inprocess"), on_finish=finish
    )
    assert result.exit_code == 0, result.reason
    assert calls == [(300, 0)]  # before the first row, for the 300 run cycles
    assert result.run_cycles == 300 and kept[0].shape == (300, 5)


def test_a_run_too_long_for_memory_ends_cleanly_before_any_drive_is_enabled(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The reserve is the first step of the session: a MemoryError there is a clean
    stop with a one-line reason, the drives never enabled."""

    def refuse(self: CycleLog, cycles: int) -> None:
        raise MemoryError(f"cannot allocate {cycles} rows")

    monkeypatch.setattr(CycleLog, "reserve", refuse)
    cfg = load_config(None, overrides={"timing.duration_s": 0.3}, environ={})
    result = run_session(cfg, RunOptions(log_path=tmp_path / "s.mcap", sim="inprocess"))
    assert result.exit_code != 0
    assert "startup phase" in result.reason and "MemoryError" in result.reason
    assert "\n" not in result.reason
    assert result.run_cycles == 0
    assert not any("ENABLED" in e for e in result.events), result.events
