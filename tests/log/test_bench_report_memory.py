"""tools/bench_report_memory.py analyses a real log both ways in child processes and
prints each one's peak memory and time; it fails when the two analyses differ."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest

from exo_hil.runtime.session import SessionResult

from .conftest import load_tool


def test_bench_report_memory_prints_both_variants_and_their_agreement(
    default_log: tuple[Path, SessionResult], capsys: pytest.CaptureFixture[str]
) -> None:
    module = load_tool("bench_report_memory")
    path, _ = default_log
    assert module.main([str(path)]) == 0
    out = capsys.readouterr().out
    for row in ("kept", "streamed", "streamed/kept: peak", "the analyses agree"):
        assert row in out
    assert "DIFFER" not in out


def test_bench_report_memory_fails_when_the_analyses_differ(
    default_log: tuple[Path, SessionResult],
    capsys: pytest.CaptureFixture[str],
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    module = load_tool("bench_report_memory")
    real = module._run

    def one_differs(variant: str, path: Path) -> dict[str, Any]:
        out: dict[str, Any] = real(variant, path)
        if variant == "streamed":
            out["found"]["commands"] += 1
        return out

    monkeypatch.setattr(module, "_run", one_differs)
    assert module.main([str(default_log[0])]) == 1
    assert "THE ANALYSES DIFFER" in capsys.readouterr().out
