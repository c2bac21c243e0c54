"""A cia402 and a moteus session over kernel SocketCAN: candump sees the frames and
cantools decodes them with the profile's DBC."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
from socketcan_support import Candump

from exo_hil.data import shipped

#: whole sessions under TCG emulation: minutes, not the project's 120 s per test (the
#: cia402 one took 99 s in a quiet hour and passed 120 s in a slow one)
pytestmark = [pytest.mark.socketcan, pytest.mark.timeout(480)]

#: profile -> (its DBC, the payload sizes of its cyclic frames, messages that must show)
PROFILES = {
    "cia402": ("cia402.dbc", None, {"SYNC", "RPDO1_1", "TPDO1_5", "TPDO2_3", "Heartbeat_2"}),
    # the moteus register reads of the limits read-back are not fixed layouts: only the
    # cyclic command (48), query (6) and reply (20) frames are in the DBC
    "moteus": ("moteus.dbc", {48, 6, 20}, {"moteus_command_1", "moteus_query_5",
                                          "moteus_reply_3"}),
}  # fmt: skip


def _size(line: str) -> int:
    data = line.split()[2].split("#", 1)[1]
    return len(data[2:] if data.startswith("#") else data) // 2


@pytest.mark.parametrize("profile", sorted(PROFILES))
def test_profile_session_over_socketcan_is_decoded_by_cantools(
    profile: str, socketcan_channel: str, candump: Candump, tmp_path: Path
) -> None:
    dbc_name, sizes, must = PROFILES[profile]
    summary = tmp_path / "summary.json"
    env = {
        **os.environ,
        # a short session: the VM runs Python far slower than a host
        "EXOHIL_SESSION__RAMP_DOWN_S": "0.05",
        "EXOHIL_SESSION__START_MOVE_S": "0",
        "EXOHIL_SESSION__STATUS_TIMEOUT_S": "5",
        # the virtual drives' process starts slowly in the VM (imports, the EDS, the DBC)
        "EXOHIL_SESSION__HEARTBEAT_TIMEOUT_S": "400",
        "EXOHIL_SESSION__PARAM_TIMEOUT_S": "10",
    }
    run = subprocess.run(
        [
            sys.executable, "-m", "exo_hil", "run", "--config", profile, "--profile", profile,
            "--bus", socketcan_channel, "--interface", "socketcan",
            "--duration", "0.1", "--log", str(tmp_path / "s.mcap"),
            "--summary-json", str(summary),
        ],
        capture_output=True, text=True, timeout=900, env=env, check=False,
    )  # fmt: skip
    assert run.returncode == 0, run.stdout + run.stderr
    result = json.loads(summary.read_text())
    assert result["run_cycles"] == 40 and result["limit_violations"] == 0
    frames = result["frames_sent"] + result["frames_received"]
    lines = candump.stop(expect=frames, timeout_s=120)
    cyclic = [line for line in lines if sizes is None or _size(line) in sizes]
    log = tmp_path / "bus.log"
    log.write_text("".join(f"{line}\n" for line in cyclic))
    dbc = shipped("dbc").joinpath(dbc_name)
    with log.open() as stdin:
        out = subprocess.run(
            [sys.executable, "-m", "cantools", "decode", "--single-line", str(dbc)],
            stdin=stdin, capture_output=True, text=True, timeout=600, check=True,
        ).stdout.splitlines()  # fmt: skip
    assert len(out) == len(cyclic) and len(cyclic) >= 40 * 5 * 2
    assert not [line for line in out if "Unknown" in line or "rror" in line]
    names = {line.partition(" :: ")[2].partition("(")[0] for line in out}
    assert must <= names
