"""tools/bench_run.py's two-loop floor: the trivial 1 kHz loop in two processes at
once, both rows reported (a second loop that dies is said, not waited on)."""

from __future__ import annotations

import importlib
import re
from pathlib import Path
from typing import Any

import pytest

_ROW = r"p50 \d+ µs, p99 \d+ µs, overruns \d+ of 200 = [\d.]+ %; steal"


def test_both_loops_give_a_row(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.syspath_prepend(str(Path(__file__).resolve().parents[2] / "tools"))
    bench_run = importlib.import_module("bench_run")  # by name: the spawned loop imports it
    text = bench_run.floor_two_loops(0.2)
    mine, theirs = text.split("\n")
    assert re.match(_ROW, mine), text
    assert re.fullmatch(r"  the second loop at once: +" + _ROW + r".*", theirs), text


def _dies(seconds: float, ready: Any, out: Any) -> None:
    ready.set()
    raise SystemExit(3)


def test_a_second_loop_that_dies_is_said(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.syspath_prepend(str(Path(__file__).resolve().parents[2] / "tools"))
    bench_run = importlib.import_module("bench_run")
    text = bench_run.floor_two_loops(0.2, child=_dies)
    assert re.fullmatch(_ROW + r".*; the second loop gave no row \(exit code 3\)", text), text
