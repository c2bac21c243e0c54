"""The master refuses drives whose settings are looser than the configuration."""

from __future__ import annotations

import threading
from collections.abc import Iterator
from pathlib import Path

import pytest

from exo_hil.cli.firmware import serve
from exo_hil.config import load_config
from exo_hil.runtime.runner import RunOptions, run_session

LOOSER = {
    "watchdog": ("watchdog_timeout_s = 10.0", "watchdog timeout is 10 s"),
    "stop mode": ('stop_mode = "sto"', "stops by STO, the config by SS1"),
    "over-speed": ("velocity_limit_rad_s = 100.0", "over-speed limit is 100 rad/s"),
    "heartbeat": ("heartbeat_period_s = 1.0", "heartbeat period is 1 s"),
    "window": ("position_max_rad = 3.0", "position window's upper end is 3 rad"),
}


@pytest.fixture
def drives(vbus_dir: Path, request: pytest.FixtureRequest) -> Iterator[str]:
    """Virtual drives on their own exovcan channel, set as the test's TOML says."""
    setting, _ = LOOSER[request.param]
    path = vbus_dir / "drives.toml"
    path.write_text(f"[drives]\n{setting}\n", encoding="utf-8")
    channel = f"set-{abs(hash(request.param)) % 10_000}"
    stop, ready = threading.Event(), threading.Event()
    thread = threading.Thread(
        target=serve,
        kwargs={
            "channel": channel,
            "interface": "exovcan",
            "config_source": str(path),
            "stop": stop,
            "ready": ready,
        },
        daemon=True,
    )
    thread.start()
    assert ready.wait(30), "the virtual drives did not start"
    yield channel
    stop.set()
    thread.join(10)


@pytest.mark.parametrize("drives", sorted(LOOSER), indirect=True)
def test_looser_drive_settings_are_refused(drives: str, request: pytest.FixtureRequest) -> None:
    _, expected = LOOSER[request.node.callspec.params["drives"]]
    cfg = load_config(
        None,
        overrides={"bus.channel": drives, "bus.interface": "exovcan", "timing.duration_s": 0.2},
        environ={},
    )
    result = run_session(cfg, RunOptions(log_path=None, sim="none"))
    assert result.exit_code == 8, result.reason
    assert expected in result.reason and "refusing to start" in result.reason
    assert result.run_cycles == 0
