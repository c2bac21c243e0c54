"""watch_parent: a child notices that its parent is gone, once; a stop ends the watch."""

from __future__ import annotations

import os
import threading

from exo_hil.runtime.process import watch_parent


def test_a_gone_parent_is_reported_once() -> None:
    calls: list[int] = []
    done = threading.Event()

    def gone() -> None:
        calls.append(1)
        done.set()

    # a pid that is not this process's parent stands for a parent that has gone
    thread = watch_parent(gone, parent=os.getppid() + 1_000_000, period_s=0.01)
    assert done.wait(2.0)
    thread.join(2.0)
    assert calls == [1] and not thread.is_alive()


def test_the_watch_ends_when_stopped_and_a_present_parent_is_not_reported() -> None:
    calls: list[int] = []
    stop = threading.Event()
    thread = watch_parent(lambda: calls.append(1), stop=stop, period_s=0.01)
    stop.wait(0.1)
    stop.set()
    thread.join(2.0)
    assert not thread.is_alive() and calls == []
