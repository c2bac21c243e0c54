"""HB-PER-01 on lockstep drives when the master stalls.

Lockstep drives whose clock stands still send an idle heartbeat on the wall clock. A
master that stalls for a heartbeat period between two SYNCs (a slow host; the SocketCAN
VM runs Python 15-80x slower) reads one such beat among the drives' cycle-counted
ones. The check must leave it out rather than report a wrong period, and must still
see the drives' period.
"""

from __future__ import annotations

import time
from collections.abc import Callable

import pytest

from exo_hil.can.codec import Codec
from exo_hil.config import load_config
from exo_hil.conformance import Harness, Status, run_suite
from exo_hil.conformance.checks_static import _next_to_stalls
from exo_hil.keys import installation_key
from exo_hil.runtime.exoskeleton_spec import exoskeleton_spec
from exo_hil.runtime.loopback import loopback_pair
from firmware_sim.exoskeleton import VirtualExoskeleton

from .conftest import VIRTUAL_OVERRIDES

pytestmark = pytest.mark.conformance


def test_cycles_next_to_a_stall() -> None:
    walls = [0.0, 0.001, 0.002, 0.2, 0.201]  # SYNCs of cycles 1..5; 3 -> 4 waited 198 ms
    assert _next_to_stalls(walls, 0, 0.1) == {3, 4}
    assert _next_to_stalls(walls, 4, 0.1) == set()  # only gaps after the check began
    assert _next_to_stalls(walls, 0, 0.5) == set()


def _stalling_harness(stall_at: Callable[[Harness], bool]) -> tuple[Harness, list[int]]:
    cfg = load_config(None, overrides=VIRTUAL_OVERRIDES, environ={})
    codec = Codec.load(cfg.bus.dbc)
    a, b = loopback_pair("hb-stall", fd=codec.is_fd)
    key = installation_key(create=True)
    exo = VirtualExoskeleton(b, codec, exoskeleton_spec(cfg), key=key)
    h = Harness(
        a, codec, cfg.robot.node_ids, period_s=cfg.timing.period_s, pace=False,
        service=exo.poll, key=key,
    )  # fmt: skip
    stalls: list[int] = []
    plain = h._wait_slot

    def wait_slot() -> None:
        plain()
        if stall_at(h) and not stalls:
            # the master stops for longer than the heartbeat period, while the drives'
            # process goes on polling the bus (as a separate process would)
            time.sleep(cfg.drives.heartbeat_period_s * 1.3)
            exo.poll(0.0)
            stalls.append(h.cycle + 1)

    h._wait_slot = wait_slot  # type: ignore[method-assign]
    h.closers = (exo, a, b)  # type: ignore[attr-defined]
    return h, stalls


def test_a_stall_of_the_master_does_not_fail_the_heartbeat_period() -> None:
    cfg = load_config(None, overrides=VIRTUAL_OVERRIDES, environ={})
    h, stalls = _stalling_harness(lambda h: len(h.tap.heartbeats) >= 2 * len(h.nodes) + 1)
    exo, a, b = h.closers  # type: ignore[attr-defined]
    try:
        suite = run_suite(h, cfg, only=("HB-PER-01",), channel="hb-stall", interface="loopback")
    finally:
        exo.close()
        a.shutdown()
        b.shutdown()
    assert stalls, "the stall was never injected"
    # the drives did send an idle heartbeat in the stall: read in the cycle of the gap
    stamped = {c for c, _, _ in h.tap.heartbeats}
    assert stamped & {stalls[0] - 1, stalls[0]}
    (hb,) = suite.results
    assert hb.status is Status.PASS, hb.summary()
    assert "idle heartbeat" in hb.detail
    periods = {g for v in hb.per_node.values() for g in v["measured_s"]}
    assert periods and all(abs(g - cfg.drives.heartbeat_period_s) < 1e-9 for g in periods)
