"""Nothing else changes: ``export --candump`` of a v2 log gives, frame for frame and
byte for byte, the frames the drive master sent and received in that session."""

from __future__ import annotations

import re
from pathlib import Path
from typing import Any

import can
import pytest
from click.testing import CliRunner

from exo_hil.cli.main import cli
from exo_hil.config import load_config
from exo_hil.profiles import exo_master as master_module
from exo_hil.profiles.exo_master import DriveMaster
from exo_hil.runtime.runner import RunOptions, run_session


class _Tee(can.Listener):
    """Passes every frame to the recorder and keeps a copy."""

    def __init__(self, inner: Any, seen: list[can.Message]) -> None:
        self.inner = inner
        self.seen = seen

    def on_message_received(self, msg: can.Message) -> None:
        self.seen.append(
            can.Message(
                timestamp=0.0,
                arbitration_id=msg.arbitration_id,
                is_extended_id=msg.is_extended_id,
                is_fd=msg.is_fd,
                bitrate_switch=msg.bitrate_switch,
                is_error_frame=msg.is_error_frame,
                is_rx=msg.is_rx,
                data=bytes(msg.data),
            )
        )
        self.inner.on_message_received(msg)

    def __getattr__(self, name: str) -> Any:
        return getattr(self.inner, name)


def _lines(path: Path) -> list[str]:
    """The candump lines without their timestamps."""
    return [line.split(" ", 1)[1] for line in path.read_text().splitlines()]


def test_export_gives_the_frames_the_session_put_on_the_bus(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    seen: list[can.Message] = []

    class TeeMaster(DriveMaster):
        def __init__(self, *args: Any, listener: Any = None, **kwargs: Any) -> None:
            super().__init__(*args, listener=_Tee(listener, seen), **kwargs)

    # the exo profile's master() builds the session's DriveMaster from this module
    monkeypatch.setattr(master_module, "DriveMaster", TeeMaster)
    cfg = load_config(None, overrides={"timing.duration_s": 0.5, "session.seed": 7}, environ={})
    log = tmp_path / "s.mcap"
    result = run_session(cfg, RunOptions(log_path=log, sim="inprocess"))
    assert result.exit_code == 0 and len(seen) > 5000
    out = tmp_path / "s.log"
    run = CliRunner().invoke(cli, ["export", str(log), "--candump", str(out)])
    assert run.exit_code == 0, run.output
    expected = tmp_path / "expected.log"
    writer = can.CanutilsLogWriter(expected, channel="vcan0")
    for msg in seen:
        msg.channel = "vcan0"
        writer.on_message_received(msg)
    writer.stop()
    assert _lines(out) == _lines(expected)
    # and the times are the session's cycle times, in order
    stamps = [float(re.match(r"\((\d+\.\d+)\)", line)[1]) for line in out.read_text().splitlines()]  # type: ignore[index]
    assert stamps == sorted(stamps)
    period = cfg.timing.period_s
    assert all(
        abs(((t - stamps[0]) / period) - round((t - stamps[0]) / period)) < 1e-2 for t in stamps
    )
