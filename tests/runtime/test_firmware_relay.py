"""The spawned virtual exoskeleton's warnings reach the session's stderr and log."""

from __future__ import annotations

import logging
import subprocess
import sys
from pathlib import Path

import pytest

from exo_hil.log import events
from exo_hil.log.file import read_log
from exo_hil.runtime import runner
from exo_hil.runtime.recorder import NullRecorder, SessionRecorder

OUTPUT = """\
exo-hil: INFO: firmware_sim.exoskeleton: virtual exoskeleton: 5 exo drives
exo-hil: WARNING: firmware_sim.exoskeleton: drive 2: command watchdog tripped at 3.1 s
Traceback-looking line that is not a log record
exo-hil: ERROR: firmware_sim.bus_side: something broke
"""


def _peer(tmp_path: Path, text: str) -> runner._Peer:
    out = tmp_path / "firmware.log"
    out.write_text(text, encoding="utf-8")
    proc = subprocess.Popen([sys.executable, "-c", "pass"])
    proc.wait()
    return runner._Peer(proc, -1, out)


def test_warnings_and_errors_go_to_stderr_and_the_log(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    path = tmp_path / "s.mcap"
    rec = SessionRecorder(path, ["a"])
    with caplog.at_level(logging.WARNING, logger="exo_hil.runtime.runner"):
        runner._relay_warnings(_peer(tmp_path, OUTPUT), rec, 5_000_000)
    rec.close()
    relayed = [
        "virtual exoskeleton: WARNING: firmware_sim.exoskeleton: drive 2: command watchdog "
        "tripped at 3.1 s",
        "virtual exoskeleton: ERROR: firmware_sim.bus_side: something broke",
    ]
    assert [r.getMessage() for r in caplog.records] == relayed
    logged = [e for e in events.read(read_log(path)) if e.message.startswith("virtual")]
    assert [e.message for e in logged] == relayed
    assert [(e.t_ns, e.level) for e in logged] == [(5_000_000, 3), (5_000_000, 4)]  # foxglove


def test_a_flood_is_cut_short_and_said_so(tmp_path: Path, caplog: pytest.LogCaptureFixture) -> None:
    text = "".join(f"exo-hil: WARNING: x: line {k}\n" for k in range(50))
    with caplog.at_level(logging.WARNING, logger="exo_hil.runtime.runner"):
        runner._relay_warnings(_peer(tmp_path, text), NullRecorder(), 0)
    got = [r.getMessage() for r in caplog.records]
    assert len(got) == runner.MAX_RELAYED
    assert got[-2] == f"virtual exoskeleton: WARNING: x: line {runner.MAX_RELAYED - 2}"
    cut = 51 - runner.MAX_RELAYED
    assert got[-1] == f"virtual exoskeleton: ... and {cut} more warnings (not shown)"


def test_a_missing_output_file_is_one_warning(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    peer = _peer(tmp_path, "")
    peer.log_path.unlink()
    with caplog.at_level(logging.WARNING, logger="exo_hil.runtime.runner"):
        runner._relay_warnings(peer, NullRecorder(), 0)
    (msg,) = [r.getMessage() for r in caplog.records]
    assert msg.startswith("the virtual exoskeleton's output ") and "No such file" in msg
