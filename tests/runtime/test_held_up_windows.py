"""A process held up at the end of a wait or a listening window still reads what came
in it: the spawned drives' ready line, another session's frames on a shared bus."""

from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path

import can
import pytest

from exo_hil.can.codec import Codec
from exo_hil.can.messages import Sync
from exo_hil.runtime import runner
from exo_hil.runtime.monitor import LISTEN_S
from exo_hil.runtime.process import READY_LINE

CODEC = Codec.load("exo.dbc")


class _HeldUpBus:
    """A bus whose frames arrive while its reader is held up past the window."""

    def __init__(self, frames: list[can.Message]) -> None:
        self.queued: list[can.Message] = []
        self.later = frames
        self.reads = 0

    def recv(self, timeout: float | None = None) -> can.Message | None:
        self.reads += 1
        if self.later:  # held up through the window; meanwhile the frames came
            time.sleep(LISTEN_S * 1.5)
            self.queued, self.later = self.later, []
            return None
        return self.queued.pop(0) if self.queued else None


def test_frames_of_another_session_that_came_in_the_window_are_heard_though_read_late() -> None:
    sync = CODEC.encode(Sync(counter=3))
    bus = _HeldUpBus(sync * 3)
    heard: list[can.Message] = []
    why = runner._busy_bus(bus, CODEC, "vcan-held", heard)  # type: ignore[arg-type]
    assert why is not None and "another drive master" in why, why
    assert len(heard) == 3


def test_a_quiet_bus_is_still_quiet() -> None:
    bus = _HeldUpBus([])
    assert runner._busy_bus(bus, CODEC, "vcan-quiet", []) is None  # type: ignore[arg-type]


def test_a_ready_line_written_while_the_session_was_held_up_counts(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The drives write their ready line; the session, held up past its deadline in
    the wait before it, looks once more and finds it (it refused a session, exit 5, on
    drives that had started in time)."""
    read_end, write_end = os.pipe()
    proc = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(5)"])
    try:
        peer = runner._Peer(proc=proc, ready_fd=read_end, log_path=tmp_path / "fw.log")
        select = runner.select.select
        held = [True]

        def held_up_select(r: list[int], w: list[int], x: list[int], timeout: float) -> object:
            if held[0]:
                held[0] = False
                time.sleep(0.3)  # past the 0.2 s deadline; the drives are ready meanwhile
                os.write(write_end, READY_LINE)
                return [], [], []
            return select(r, w, x, timeout)

        monkeypatch.setattr(runner.select, "select", held_up_select)
        assert runner._await_ready(peer, 0.2) is None
    finally:
        proc.kill()
        proc.wait()
        os.close(read_end)
        os.close(write_end)


def test_the_session_listens_once_more_after_its_window_before_it_starts_drives() -> None:
    """The bring-up's listening window (a session on real drives): the master polls, is
    held up past the window while another master's SYNCs come, and reads them once
    more before the refusal is judged."""
    from types import SimpleNamespace

    from exo_hil.errors import SecondMasterError
    from exo_hil.runtime.bringup import BringUp

    heard: list[str] = []
    pending: list[str] = []

    def poll(timeout_s: float) -> int:
        if not heard and not pending:
            time.sleep(LISTEN_S * 1.5)  # held up; another master's SYNC meanwhile
            pending.append("SYNC")
            return 0
        heard.extend(pending)
        pending.clear()
        return len(heard)

    def error(before_start: bool = False) -> SecondMasterError | None:
        return SecondMasterError("another drive master: SYNC") if heard else None

    session = SimpleNamespace(
        master=SimpleNamespace(service=None, poll=poll),
        watch=SimpleNamespace(error=error),
    )
    session._refuse_other_senders = lambda: BringUp._refuse_other_senders(session)  # type: ignore[arg-type]
    with pytest.raises(SecondMasterError, match="another drive master"):
        BringUp._listen_for_masters(session)  # type: ignore[arg-type]
