"""Bounded fuzzing of an enabled session (see ``tools/fuzz_session.py``)."""

from __future__ import annotations

import importlib.util
import json
import os
import sys
from pathlib import Path
from types import ModuleType

import pytest

from exo_hil.conformance.procs import short_vbus_dir

pytestmark = pytest.mark.slow

TOOL = Path(__file__).resolve().parents[2] / "tools" / "fuzz_session.py"


def _tool() -> ModuleType:
    spec = importlib.util.spec_from_file_location("fuzz_session", TOOL)
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    sys.modules["fuzz_session"] = mod
    spec.loader.exec_module(mod)
    return mod


def test_fuzzed_session_keeps_limits_and_counts_every_reject(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    tool = _tool()
    with short_vbus_dir("exf") as d:
        monkeypatch.setenv("EXOHIL_VBUS_DIR", str(d))
        res = tool.fuzz(4000, 7, d, per_sync=4)
    out = os.environ.get("EXOHIL_FUZZ_REPORT")
    if out:
        Path(out).write_text(json.dumps(res.to_json(), indent=2) + "\n", encoding="utf-8")
    assert res.frames_sent >= 2000, res.to_json()
    assert res.firmware_alive, "the firmware process died"
    assert res.run_exit == 0, res.session_reason
    assert res.violations == 0
    assert res.all_counted, (res.expected_rejects, res.counted_rejects)
    assert res.foreign_frames > 0 and res.master_frames > 0  # both kinds were exercised
    assert res.master_rejected is not None and 0 < res.master_rejected <= res.master_frames
