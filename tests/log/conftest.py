"""Fixtures of the session-log tests: one real session log, writers to kill, and the
benchmark scripts of ``tools/`` as modules."""

from __future__ import annotations

import importlib.util
import subprocess
import sys
import textwrap
from collections.abc import Callable
from pathlib import Path
from types import ModuleType

import pytest

from exo_hil.config import load_config
from exo_hil.log.schema import message_class
from exo_hil.runtime.runner import RunOptions, run_session
from exo_hil.runtime.session import SessionResult


def load_tool(name: str) -> ModuleType:
    """``tools/<name>.py`` imported as a module (the scripts are not a package)."""
    path = Path(__file__).resolve().parents[2] / "tools" / f"{name}.py"
    spec = importlib.util.spec_from_file_location(name, path)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.fixture(scope="session")
def default_log(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, SessionResult]:
    """A default session (example3, in-process drives), 1 s, and its result."""
    path = tmp_path_factory.mktemp("log") / "default.mcap"
    cfg = load_config(None, overrides={"timing.duration_s": 1.0}, environ={})
    result = run_session(cfg, RunOptions(log_path=path, sim="inprocess"))
    assert result.exit_code == 0, result.reason
    return path, result


def killed_writer(path: Path, cycles: int, *, chunk_size: int = 4096) -> None:
    """Write ``cycles`` cycles of records with the session recorder in a child
    process that then dies without closing the log (``os._exit``: as SIGKILL)."""
    script = textwrap.dedent(
        f"""
        import os, can
        from exo_hil.runtime.recorder import SessionRecorder
        rec = SessionRecorder({str(path)!r}, ["a", "b"], chunk_size={chunk_size},
                              clock_ns=lambda: t)
        rec.add_metadata("exo_hil.config", {{"name": "t", "toml": "name = 't'"}})
        rec.drive_states([1, 2], ["OPERATION_ENABLED"] * 2, [0, 0])
        for i in range({cycles}):
            t = 1_000_000 * (i + 1)
            rec.on_message_received(can.Message(arbitration_id=0x181, data=bytes([i % 256] * 8)))
            rec.joint_state("/joint_states", t, [0.1 * i, 0.2], [1.0, 2.0], [0.0, 0.5])
            rec.controller(t, i, "run", "mfacc", 1e-5, {{"psi1": [1.0, float(i)]}})
            rec.drives(t, i, [i % 16, i % 16], 0)
            rec.timing(t, i, "run", 1e-4, 0.0, 0)
        os._exit(0)
        """
    )
    subprocess.run([sys.executable, "-c", script], check=True, timeout=120)


@pytest.fixture
def count_parses(monkeypatch: pytest.MonkeyPatch) -> Callable[[ModuleType], list[int]]:
    """``count_parses(channel)`` makes ``channel``'s reader parse through a protobuf
    class that records each message it parses (its length, in the returned list)."""

    def install(channel: ModuleType) -> list[int]:
        real = message_class(channel.SCHEMA_NAME, channel.schema_data())
        parsed: list[int] = []

        class Counting:
            @staticmethod
            def FromString(data: bytes) -> object:
                parsed.append(len(data))
                return real.FromString(data)

        monkeypatch.setattr(channel, "message_class", lambda *_: Counting)
        return parsed

    return install
