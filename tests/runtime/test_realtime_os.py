"""The OS side of --clock realtime: SCHED_FIFO, mlockall, one core per process; each
refusal one stderr line, everything restored after the session."""

from __future__ import annotations

import errno
import os
from dataclasses import replace
from typing import Any

import pytest

from exo_hil.can.vbus.spin import duty_guard
from exo_hil.config import load_config
from exo_hil.runtime import clock as clockmod
from exo_hil.runtime.clock import realtime_os
from exo_hil.runtime.runner import realtime_scheduling


class FakeOs:
    """Records the scheduling calls instead of making them; ``refuse`` names those that
    fail with EPERM."""

    def __init__(self, refuse: set[str] = frozenset(), cpus: set[int] | None = None) -> None:
        self.refuse = refuse
        self.cpus = set(cpus if cpus is not None else {0, 1})
        self.policy = (0, 0)
        self.locked = False
        self.calls: list[str] = []

    def install(self, monkeypatch: pytest.MonkeyPatch) -> None:
        monkeypatch.setattr(os, "sched_getaffinity", lambda pid: set(self.cpus))
        monkeypatch.setattr(os, "sched_setaffinity", self.setaffinity)
        monkeypatch.setattr(os, "sched_getscheduler", lambda pid: self.policy[0])
        monkeypatch.setattr(os, "sched_getparam", lambda pid: os.sched_param(self.policy[1]))
        monkeypatch.setattr(os, "sched_setscheduler", self.setscheduler)
        monkeypatch.setattr(clockmod, "_libc_call", self.libc)
        # the kernel's realtime share: none (unthrottled) unless a test sets one
        monkeypatch.setattr(clockmod, "rt_share", lambda: None)

    def _check(self, what: str) -> None:
        if what in self.refuse:
            raise PermissionError(errno.EPERM, "Operation not permitted")

    def setaffinity(self, pid: int, cpus: Any) -> None:
        self._check("affinity")
        self.cpus = set(cpus)
        self.calls.append(f"affinity {sorted(cpus)}")

    def setscheduler(self, pid: int, policy: int, param: Any) -> None:
        self._check("scheduler")
        self.policy = (policy, param.sched_priority)
        self.calls.append(f"scheduler {policy} {param.sched_priority}")

    def libc(self, name: str, *args: int) -> None:
        self._check(name)
        self.locked = name == "mlockall"
        self.calls.append(name)


def test_each_step_is_applied_and_undone(monkeypatch: pytest.MonkeyPatch) -> None:
    fake = FakeOs()
    fake.install(monkeypatch)
    monkeypatch.setattr(clockmod, "rt_share", lambda: 0.95)  # the kernel's default
    said: list[str] = []
    assert duty_guard() is None
    with realtime_os(
        "master", priority=10, lock_memory=True, affinity=True, warn=said.append
    ) as applied:
        assert applied == ["cpu 0", "mlockall", "SCHED_FIFO 10", "processor share under 85%"]
        assert fake.cpus == {0} and fake.locked and fake.policy == (os.SCHED_FIFO, 10)
        guard = duty_guard()
        assert guard is not None and guard.limit == pytest.approx(0.85)
    assert said == []
    assert fake.cpus == {0, 1} and not fake.locked and fake.policy == (0, 0)
    assert duty_guard() is None


@pytest.mark.parametrize("share", [None, 0.95])
def test_no_guard_without_realtime_priority_or_kernel_throttling(
    monkeypatch: pytest.MonkeyPatch, share: float | None
) -> None:
    """The spins are guarded only where the kernel would throttle them: under SCHED_FIFO
    with a realtime share set (not -1)."""
    FakeOs().install(monkeypatch)
    monkeypatch.setattr(clockmod, "rt_share", lambda: share)
    with realtime_os("master", priority=10 if share is None else 0, lock_memory=False,
                     affinity=False) as applied:  # fmt: skip
        assert duty_guard() is None
        assert not any("processor share" in a for a in applied)


def test_the_drives_take_the_other_core(monkeypatch: pytest.MonkeyPatch) -> None:
    fake = FakeOs(cpus={2, 5, 7})
    fake.install(monkeypatch)
    with realtime_os("drives", priority=0, lock_memory=False, affinity=True) as applied:
        assert applied == ["cpu 7"] and fake.cpus == {7}
    assert fake.calls == ["affinity [7]", "affinity [2, 5, 7]"]


@pytest.mark.parametrize(
    ("refused", "words"),
    [
        ("scheduler", "realtime priority (SCHED_FIFO 10) not permitted (EPERM)"),
        ("mlockall", "locked memory (mlockall) not permitted (EPERM)"),
        ("affinity", "cpu affinity (CPU 0) not permitted (EPERM)"),
    ],
)
def test_a_step_the_os_refuses_is_one_line_and_the_others_go_on(
    monkeypatch: pytest.MonkeyPatch, refused: str, words: str
) -> None:
    fake = FakeOs(refuse={refused})
    fake.install(monkeypatch)
    said: list[str] = []
    with realtime_os(
        "master", priority=10, lock_memory=True, affinity=True, warn=said.append
    ) as applied:
        assert len(applied) == 2
    assert len(said) == 1 and "\n" not in said[0]
    assert said[0].startswith("exo-hil: ") and words in said[0]
    assert fake.cpus == {0, 1} and not fake.locked and fake.policy == (0, 0)


def test_a_memory_lock_over_the_limit_says_which_limit(monkeypatch: pytest.MonkeyPatch) -> None:
    fake = FakeOs()
    fake.install(monkeypatch)

    def over(name: str, *args: int) -> None:
        raise OSError(errno.ENOMEM, "Cannot allocate memory")

    monkeypatch.setattr(clockmod, "_libc_call", over)
    said: list[str] = []
    with realtime_os("master", priority=0, lock_memory=True, affinity=False, warn=said.append):
        pass
    assert said == [
        "exo-hil: locked memory (mlockall) exceeds RLIMIT_MEMLOCK (ENOMEM): pages may fault"
    ]


def test_one_allowed_cpu_is_said_and_not_pinned(monkeypatch: pytest.MonkeyPatch) -> None:
    fake = FakeOs(cpus={3})
    fake.install(monkeypatch)
    said: list[str] = []
    with realtime_os("drives", priority=0, lock_memory=False, affinity=True, warn=said.append):
        pass
    assert said == [
        "exo-hil firmware: cpu affinity not applied: only CPU [3] allowed to this process"
    ]
    assert fake.calls == []


def test_the_default_warning_goes_to_stderr(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    FakeOs(refuse={"scheduler"}).install(monkeypatch)
    with realtime_os("master", priority=5, lock_memory=False, affinity=False):
        pass
    out = capsys.readouterr()
    assert out.out == ""
    assert out.err.count("\n") == 1 and "SCHED_FIFO 5) not permitted" in out.err


def test_bad_arguments_are_refused() -> None:
    with (
        pytest.raises(ValueError, match="role must be one of master, drives"),
        realtime_os("plant", priority=0, lock_memory=False, affinity=False),
    ):
        pass
    with (
        pytest.raises(ValueError, match=r"priority must be 0\.\.99"),
        realtime_os("master", priority=120, lock_memory=False, affinity=False),
    ):
        pass


def test_only_a_realtime_session_asks_the_os(monkeypatch: pytest.MonkeyPatch) -> None:
    fake = FakeOs()
    fake.install(monkeypatch)
    cfg = load_config(None)
    with realtime_scheduling(cfg, "master"):
        assert fake.calls == []  # lockstep: the normal scheduler
    rt = replace(cfg, timing=replace(cfg.timing, clock="realtime", lock_memory=False))
    with realtime_scheduling(rt, "master"):
        assert fake.calls == ["affinity [0]", f"scheduler {os.SCHED_FIFO} 10"]
    off = replace(rt, timing=replace(rt.timing, realtime_priority=0, cpu_affinity=False))
    fake.calls.clear()
    with realtime_scheduling(off, "master"):
        assert fake.calls == []


def test_the_real_os_calls_are_undone(monkeypatch: pytest.MonkeyPatch) -> None:
    """Without fakes: whatever this machine permits is undone after the block."""
    before = (os.sched_getaffinity(0), os.sched_getscheduler(0))
    said: list[str] = []
    with realtime_os("master", priority=1, lock_memory=True, affinity=True, warn=said.append) as a:
        assert len(a) + len(said) == 3 or len(os.sched_getaffinity(0)) == 1
    assert (os.sched_getaffinity(0), os.sched_getscheduler(0)) == before


def test_the_timing_keys_are_checked() -> None:
    from exo_hil.errors import ConfigError

    with pytest.raises(ConfigError, match="realtime_priority"):
        load_config(None, overrides={"timing": {"realtime_priority": 100}})
    with pytest.raises(ConfigError, match="spin_us"):
        load_config(None, overrides={"timing": {"spin_us": -1}})
