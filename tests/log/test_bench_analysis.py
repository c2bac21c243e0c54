"""tools/bench_analysis.py runs on a real session log: every fast reader agrees with
its reference there (the script asserts it) and every row is printed."""

from __future__ import annotations

from pathlib import Path

import pytest

from exo_hil.runtime.session import SessionResult

from .conftest import load_tool


def test_bench_analysis_prints_every_reader_against_its_reference(
    default_log: tuple[Path, SessionResult], capsys: pytest.CaptureFixture[str]
) -> None:
    module = load_tool("bench_analysis")
    path, _ = default_log
    assert module.main([str(path), "--repeat", "1"]) == 0
    out = capsys.readouterr().out
    rows = ("/controller", "/joint_states", "/joint_targets", "/timing", "/can frames")
    for row in (*rows, "limits audit"):
        assert row in out
    assert "analyze (after the read)" in out
