"""Starting and reaping the processes of an end-to-end test: firmware, sessions.

Children get their standard streams detached (``/dev/null`` in, a log file out), a
session of their own, and ``EXOHIL_VBUS_DIR`` of the caller, so a test's exovcan
broker is its own. :func:`stop` ends one child by its pid, never by name.
"""

from __future__ import annotations

import contextlib
import os
import shutil
import signal
import subprocess
import sys
import tempfile
from collections.abc import Iterator, Mapping, Sequence
from pathlib import Path

__all__ = ["exo_hil_cmd", "short_vbus_dir", "spawn", "stop"]


def exo_hil_cmd(*args: str) -> list[str]:
    """``python -m exo_hil ARGS`` with this interpreter."""
    return [sys.executable, "-m", "exo_hil", *args]


def spawn(
    cmd: Sequence[str], log_path: Path, env: Mapping[str, str] | None = None
) -> subprocess.Popen[bytes]:
    """Start ``cmd`` detached: stdin /dev/null, stdout+stderr to ``log_path``."""
    full_env = dict(os.environ)
    if env:
        full_env.update(env)
    out = open(log_path, "ab")  # noqa: SIM115 - handed to the child, closed below
    try:
        return subprocess.Popen(
            list(cmd),
            stdin=subprocess.DEVNULL,
            stdout=out,
            stderr=subprocess.STDOUT,
            start_new_session=True,
            env=full_env,
        )
    finally:
        out.close()


def stop(proc: subprocess.Popen[bytes], timeout_s: float = 10.0) -> int:
    """SIGTERM, then SIGKILL after ``timeout_s``; always reaped. Returns the exit code."""
    if proc.poll() is None:
        with contextlib.suppress(ProcessLookupError):
            proc.send_signal(signal.SIGTERM)
        try:
            proc.wait(timeout_s)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(timeout_s)
    return proc.returncode


@contextlib.contextmanager
def short_vbus_dir(prefix: str = "exc") -> Iterator[Path]:
    """A fresh ``/tmp/<prefix>XXXX`` for ``EXOHIL_VBUS_DIR`` (socket paths: 108 bytes at most)."""
    d = Path(tempfile.mkdtemp(prefix=prefix, dir="/tmp"))
    try:
        yield d
    finally:
        shutil.rmtree(d, ignore_errors=True)
