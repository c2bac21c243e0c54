"""A lockstep session's results do not depend on how its frames cross the bus.

In one process (what ``exo-hil reproduce`` runs) the same seed gives bit-identical
results, RMS errors, audits and candump exports whether the frames cross the
loopback bus in batches or one by one (the fallback of ``exo_hil.can.batch``). The
export is compared frame by frame without its timestamps and heartbeats: the
bring-up phase runs on the wall clock, so two runs of the same session differ in
those already.

Across processes a lockstep session is not reproducible bit for bit on any
transport: how many SYNCs the master sends while the drives' process comes up
depends on the wall clock. There the test is that the session runs cleanly both
through the exovcan ring (the default) and through the broker (the transport before
it, ``relay=True``).
"""

from __future__ import annotations

from dataclasses import asdict
from pathlib import Path
from typing import Any

import can
import pytest

from exo_hil.can import batch, vbus
from exo_hil.config import load_config
from exo_hil.report.analysis import analyze
from exo_hil.report.frames import valid_frames
from exo_hil.report.logfile import read_log
from exo_hil.runtime.runner import RunOptions, run_session

from .nonces import without_nonces

pytestmark = pytest.mark.timeout(600)

#: what may differ between two runs of one lockstep session: wall-clock figures
_WALL = {
    "wall_s", "run_wall_s", "jitter_p50_s", "jitter_p99_s", "work_p50_s", "work_p99_s",
    "overruns", "log_path",
}  # fmt: skip


def _outcome(cfg: Any, log: Path, sim: str) -> dict[str, Any]:
    """The run's result (wall-clock figures left out), audit and frames as exported."""
    res = run_session(cfg, RunOptions(log_path=log, sim=sim))
    assert res.exit_code == 0, res.reason
    slog = read_log(log)
    audit = analyze(slog, keep_series=False)
    frames, skipped = valid_frames(slog)
    export = [
        (d, f.arbitration_id, without_nonces(f.arbitration_id, bytes(f.data)), f.is_fd, f.dlc)
        for d, f in frames
        if not 0x700 < f.arbitration_id < 0x780  # heartbeats: on the wall clock, in bring-up
    ]
    result = {k: v for k, v in asdict(res).items() if k not in _WALL}
    result["events"] = [e for e in res.events if "µs" not in e and " ms" not in e]
    return {
        "result": result,
        "violations": audit.violations,
        "rms": (audit.rms_velocity_error, audit.rms_position_error),
        "export": export,
        "skipped": skipped,
    }


def test_a_cross_process_session_runs_cleanly_through_the_ring_and_through_the_broker(
    tmp_path: Path, vbus_dir: Path
) -> None:
    channel = "vcan-identical"
    cfg = load_config(None, overrides={"timing.duration_s": 0.6, "bus.channel": channel})
    keep = can.Bus(interface="exovcan", channel="keepalive")  # the broker keeps settings
    try:
        ring = _outcome(cfg, tmp_path / "ring.mcap", "process")
        assert vbus.stats(channel).relay is False
        vbus.configure(channel, relay=True, reset_stats=True)
        relayed = _outcome(cfg, tmp_path / "relay.mcap", "process")
        st = vbus.stats(channel)
        assert st.relay is True and st.frames > 1000  # the second run did go through it
    finally:
        keep.shutdown()
    for run in (ring, relayed):
        result = run["result"]
        assert result["run_cycles"] >= 500 and result["rejected_frames"] == {}
        assert run["violations"] == 0 and run["skipped"] == 0
        assert result["frames_received"] >= 5 * result["run_cycles"]  # every status arrived


def test_in_process_results_are_the_same_in_batches_and_frame_by_frame(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    cfg = load_config(None, overrides={"timing.duration_s": 0.6})
    batched = _outcome(cfg, tmp_path / "batched.mcap", "inprocess")

    plain_io = batch.batch_io

    def frame_by_frame(bus: can.BusABC) -> tuple[batch.SendBatch, batch.RecvBatch]:
        class Plain:  # the bus without its batch methods: the seam's fallback loops
            send, recv = bus.send, bus.recv

        return plain_io(Plain())  # type: ignore[arg-type]

    import exo_hil.profiles.exo_master as master_mod
    import firmware_sim.exoskeleton as exo_mod

    monkeypatch.setattr(master_mod, "batch_io", frame_by_frame)
    monkeypatch.setattr(exo_mod, "batch_io", frame_by_frame)
    one_by_one = _outcome(cfg, tmp_path / "plain.mcap", "inprocess")
    assert batched["result"]["rms_velocity_error"]
    assert batched == one_by_one
