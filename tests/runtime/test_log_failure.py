"""A session whose log cannot be written any more stops the drives safely and says so."""

from __future__ import annotations

import errno
import subprocess
import sys
from pathlib import Path
from typing import IO, Any

import pytest

from exo_hil.config import load_config
from exo_hil.report.analysis import analyze
from exo_hil.report.logfile import read_log
from exo_hil.runtime import recorder as recorder_module
from exo_hil.runtime.runner import RunOptions, run_session


class _FillsUp:
    """A file that takes ``room`` bytes, then fails as a full disk does."""

    def __init__(self, f: IO[bytes], room: int) -> None:
        self._f = f
        self.room = room

    def write(self, data: bytes) -> int:
        if len(data) > self.room:
            raise OSError(errno.ENOSPC, "No space left on device")
        self.room -= len(data)
        return self._f.write(data)

    def __getattr__(self, name: str) -> Any:
        return getattr(self._f, name)


def test_a_full_disk_mid_session_ends_in_a_safe_stop(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    def open_small(path: Any, mode: str = "r", *args: Any, **kwargs: Any) -> Any:
        f = open(path, mode, *args, **kwargs)  # noqa: SIM115 - the recorder closes it
        return _FillsUp(f, 400_000) if "w" in mode else f

    monkeypatch.setattr(recorder_module, "open", open_small, raising=False)
    cfg = load_config(None, overrides={"timing.duration_s": 3.0}, environ={})
    log = tmp_path / "full.mcap"
    result = run_session(cfg, RunOptions(log_path=log, sim="inprocess"))
    assert result.exit_code == 1
    assert "cannot write the session log" in result.reason and "No space" in result.reason
    assert 0 < result.run_cycles < 3000  # stopped mid-run
    assert any(e.startswith("safe stop") for e in result.events)
    assert any("confirmed the quick stop" in e or "e-stop" in e for e in result.events)
    assert result.limit_violations == 0
    session = read_log(log)  # what reached the disk is a log cut after a complete chunk
    assert session.truncated
    analysis = analyze(session)
    assert analysis.commands > 0 and analysis.violations == 0


def _exo_hil(*args: str, cwd: Path) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "exo_hil", *args],
        capture_output=True,
        text=True,
        timeout=120,
        cwd=cwd,
    )


def test_an_unwritable_log_is_one_line_and_no_session(tmp_path: Path) -> None:
    run = _exo_hil(
        "run", "--sim", "inprocess", "--duration", "0.2", "--log", "/dev/full", cwd=tmp_path
    )
    assert run.returncode == 1, run.stderr
    assert "Traceback" not in run.stderr
    assert "/dev/full: cannot write the session log" in run.stderr.strip().splitlines()[-1]
    folder = _exo_hil(
        "run", "--sim", "inprocess", "--duration", "0.2", "--log", str(tmp_path), cwd=tmp_path
    )
    assert folder.returncode == 2, folder.stderr
    assert "cannot create the session log" in folder.stderr and "Traceback" not in folder.stderr


@pytest.mark.parametrize("under", ["x.mcap", "y/x.mcap"])
def test_a_file_where_the_log_needs_a_folder_is_named(tmp_path: Path, under: str) -> None:
    from exo_hil.errors import LogPathError
    from exo_hil.runtime.recorder import SessionRecorder

    (tmp_path / "afile").write_text("")
    path = tmp_path / "afile" / under
    with pytest.raises(LogPathError) as err:
        SessionRecorder(path, ["a"])
    assert str(err.value) == (
        f"{path}: cannot create the session log: {tmp_path / 'afile'} is a file, expected a folder"
    )


def test_the_summary_may_not_overwrite_the_log(tmp_path: Path) -> None:
    log = tmp_path / "s.mcap"
    run = _exo_hil(
        "run", "--sim", "inprocess", "--duration", "0.2", "--log", str(log),
        "--summary-json", str(log), cwd=tmp_path,
    )  # fmt: skip
    assert run.returncode == 2
    assert "--summary-json" in run.stderr and "the session log" in run.stderr
    assert not log.exists()  # refused before the session
    bad = _exo_hil(
        "run", "--sim", "inprocess", "--duration", "0.2", "--log", "none",
        "--summary-json", str(tmp_path), cwd=tmp_path,
    )  # fmt: skip
    assert bad.returncode == 2 and "is a directory" in bad.stderr


def test_a_file_written_whole_has_the_mode_of_any_new_file(tmp_path: Path) -> None:
    import os
    import stat

    from exo_hil.output import write_whole

    umask = os.umask(0)
    os.umask(umask)
    out = tmp_path / "sub" / "summary.json"
    write_whole(out, b"{}", "--summary-json")
    assert out.read_bytes() == b"{}"
    assert stat.S_IMODE(out.stat().st_mode) == 0o666 & ~umask
    assert [p.name for p in out.parent.iterdir()] == ["summary.json"]  # no temporary left
