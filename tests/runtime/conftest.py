"""Fixtures of the runtime tests: an isolated exovcan directory per test."""

from __future__ import annotations

import os
import shutil
import signal
import tempfile
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from exo_hil.can import vbus


def _gone(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return True
    return False


@pytest.fixture
def vbus_dir(monkeypatch: pytest.MonkeyPatch) -> Iterator[Path]:
    """A private rendezvous directory for the cross-process bus (short path)."""
    d = Path(tempfile.mkdtemp(prefix="exort-", dir="/tmp"))
    monkeypatch.setenv("EXOHIL_VBUS_DIR", str(d))
    monkeypatch.setenv("EXOHIL_VBUS_GRACE_S", "0.3")
    yield d
    pid = vbus.broker_pid(d)
    deadline = time.monotonic() + 10
    while pid and pid > 0 and not _gone(pid) and time.monotonic() < deadline:
        time.sleep(0.05)
    if pid and pid > 0 and not _gone(pid):
        os.kill(pid, signal.SIGTERM)
    shutil.rmtree(d, ignore_errors=True)
