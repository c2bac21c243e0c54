"""The exovcan cross-process bus: delivery, order, faults, broker life, open_bus."""

from __future__ import annotations

import itertools
import json
import logging
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator
from pathlib import Path

import can
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from exo_hil.can import open_bus, vbus
from exo_hil.can.busload import frame_time_s
from exo_hil.can.vbus.protocol import LOG_NAME
from exo_hil.errors import BusError

PEER = str(Path(__file__).with_name("vbus_peer.py"))
pytestmark = pytest.mark.timeout(90)


def _gone(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().split(")")[-1].split()[0] in ("Z", "X")
    except FileNotFoundError:
        return True


def _wait(cond: object, timeout: float = 15.0) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if cond():  # type: ignore[operator]
            return True
        time.sleep(0.02)
    return False


@pytest.fixture
def vdir(monkeypatch: pytest.MonkeyPatch) -> Iterator[Path]:
    """An isolated rendezvous directory (short path: AF_UNIX paths max 108 bytes)."""
    d = Path(tempfile.mkdtemp(prefix="exovb-", dir="/tmp"))
    monkeypatch.setenv("EXOHIL_VBUS_DIR", str(d))
    monkeypatch.setenv("EXOHIL_VBUS_GRACE_S", "0.3")
    yield d
    pid = vbus.broker_pid(d)
    if pid and pid > 0 and not _wait(lambda: _gone(pid), 10):
        os.kill(pid, signal.SIGTERM)  # a broker this test started
        _wait(lambda: _gone(pid), 5)
    shutil.rmtree(d, ignore_errors=True)


def _spawn(role: str, out: Path, **opt: object) -> subprocess.Popen[bytes]:
    return subprocess.Popen(
        [sys.executable, PEER, role, str(out), json.dumps(opt)],
        stdin=subprocess.DEVNULL,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
    )


def _join(procs: list[subprocess.Popen[bytes]], timeout: float = 80.0) -> None:
    try:
        for p in procs:
            _, err = p.communicate(timeout=timeout)
            assert p.returncode == 0, err.decode()[-2000:]
    finally:
        for p in procs:
            if p.poll() is None:
                p.kill()
                p.wait()


def test_in_process_send_recv_own_filters_fd_error_frames(vdir: Path) -> None:
    a = can.Bus(interface="exovcan", channel="c1")
    b = can.Bus(
        interface="exovcan",
        channel="c1",
        receive_own_messages=True,
        can_filters=[{"can_id": 0x100, "can_mask": 0x700}],
    )
    other = can.Bus(interface="exovcan", channel="c2")
    classic = can.Bus(interface="exovcan", channel="c1", fd=False)
    try:
        a.send(can.Message(arbitration_id=0x200, is_extended_id=False, data=b"x"))  # filtered
        a.send(
            can.Message(
                arbitration_id=0x101,
                is_extended_id=False,
                data=bytes(range(24)),
                is_fd=True,
                bitrate_switch=True,
            )
        )
        m = b.recv(2)
        assert m is not None and m.arbitration_id == 0x101 and m.is_fd and m.bitrate_switch
        assert m.data == bytes(range(24)) and m.is_rx
        b.send(can.Message(arbitration_id=0x102, is_extended_id=False, data=b"own"))
        own = b.recv(2)
        assert own is not None and own.data == b"own" and not own.is_rx
        got_a = a.recv(2)
        assert got_a is not None and got_a.arbitration_id == 0x102
        a.send(can.Message(is_error_frame=True, arbitration_id=0x20000004, data=bytes(8)))
        err = classic.recv(2)  # first the two classic frames sent so far, then the error frame
        seen = [err]
        while err is not None and not err.is_error_frame:
            err = classic.recv(2)
            seen.append(err)
        assert err is not None and err.is_error_frame and len(seen) == 3
        assert [m.arbitration_id for m in seen[:2] if m is not None] == [0x200, 0x102]
        with pytest.raises(can.CanOperationError, match="fd=False"):
            classic.send(can.Message(arbitration_id=1, is_fd=True, data=bytes(12)))
        assert other.recv(0.05) is None  # channels are separate
        assert a.fileno() > 0
        st = vbus.stats("c1")
        assert st.clients == 3 and st.frames == 4 and st.error_frames == 1
        assert st.bits > 0 and st.load > 0
    finally:
        for bus in (a, b, other, classic):
            bus.shutdown()


def test_non_waiting_receive_keeps_batch_order_and_filters(vdir: Path) -> None:
    """``recv(0)`` and leftovers of a batch skip python-can's loop; filters still hold."""
    a = can.Bus(interface="exovcan", channel="fast")
    plain = can.Bus(interface="exovcan", channel="fast")
    filtered = can.Bus(
        interface="exovcan", channel="fast", can_filters=[{"can_id": 0x101, "can_mask": 0x7FF}]
    )
    try:
        batch = [can.Message(arbitration_id=0x100 + i, is_extended_id=False) for i in range(4)]
        a.send_batch(batch)
        first = plain.recv(2)
        rest = [plain.recv(0.0) for _ in range(3)]
        got = [m.arbitration_id for m in [first, *rest] if m is not None]
        assert got == [0x100, 0x101, 0x102, 0x103]
        assert plain.recv(0.0) is None  # drained: a non-waiting poll returns at once
        m = filtered.recv(2)
        assert m is not None and m.arbitration_id == 0x101
        assert filtered.recv(0.0) is None  # 0x102, 0x103 do not pass the filter
    finally:
        for bus in (a, plain, filtered):
            bus.shutdown()


def test_three_processes_exchange_10000_frames_in_one_global_order(vdir: Path) -> None:
    n_peers, counts = 3, [3334, 3333, 3333]
    total = sum(counts)
    outs = [vdir / f"peer{i}.json" for i in range(n_peers)]
    listen_out = vdir / "listen.json"
    keep = can.Bus(interface="exovcan", channel="keepalive")  # keeps the broker for stats
    try:
        procs = [_spawn("listen", listen_out, expect=total)]
        procs += [
            _spawn(
                "peer",
                outs[i],
                index=i,
                count=counts[i],
                n_clients=n_peers + 1,
                expect=total - counts[i],
            )
            for i in range(n_peers)
        ]
        _join(procs)
        st = vbus.stats("vcan0")
    finally:
        keep.shutdown()
    heard = [tuple(x) for x in json.loads(listen_out.read_text())["got"]]
    assert len(heard) == total and len(set(heard)) == total  # no loss, no duplicates
    for i in range(n_peers):
        seqs = [s for _, sender, s in heard if sender == i]
        assert seqs == list(range(counts[i]))  # no reordering per sender
        got = [tuple(x) for x in json.loads(outs[i].read_text())["got"]]
        # every peer saw the others' frames in exactly the listener's (global) order
        assert got == [h for h in heard if h[1] != i]
    assert st.frames == total and st.delivered == total * n_peers


def test_fault_injection_drops_exactly_the_seeded_frames(vdir: Path) -> None:
    ids = [0x181, 0x182, 0x183, 0x184, 0x185]
    cfg = vbus.FaultConfig(seed=1234, drop=0.1, silence_nodes=frozenset({5}))
    count = 10_000
    # A bus on another channel keeps the broker (and the configuration) alive.
    keep = can.Bus(interface="exovcan", channel="keepalive")
    try:
        vbus.configure("faulty", faults=cfg)
        outs = [vdir / f"rx{i}.json" for i in range(3)]
        injector = vbus.FaultInjector(cfg)
        expected = []
        for seq in range(count):
            fid = ids[seq % len(ids)]
            action = injector.decide(fid, bytes(8))[0]
            if action is vbus.faults.Action.DELIVER:
                expected.append([fid, 0, seq])
        procs = [_spawn("listen", o, channel="faulty", expect=len(expected)) for o in outs]
        procs.append(
            _spawn(
                "send",
                vdir / "tx.json",
                channel="faulty",
                index=0,
                ids=ids,
                count=count,
                n_clients=4,
            )
        )
        _join(procs)
        for o in outs:
            assert json.loads(o.read_text())["got"] == expected
        st = vbus.stats("faulty")
        assert st.silenced == count // 5
        assert st.dropped == count - count // 5 - len(expected)
        assert 0.05 * count < st.dropped < 0.12 * count
    finally:
        keep.shutdown()


def test_corruption_and_duplication_are_seeded(vdir: Path) -> None:
    cfg = vbus.FaultConfig(seed=9, corrupt=0.2, duplicate=0.2)
    tx = can.Bus(interface="exovcan", channel="cd")
    rx = can.Bus(interface="exovcan", channel="cd")
    try:
        vbus.configure("cd", faults=cfg)
        inj = vbus.FaultInjector(cfg)
        want = []
        for i in range(200):
            data = bytes([i, 0, 0, 0, 0, 0, 0, 0])
            _, out, copies, _ = inj.decide(0x181, data)
            want += [out] * copies
            tx.send(can.Message(arbitration_id=0x181, is_extended_id=False, data=data))
        got = []
        while len(got) < len(want):
            m = rx.recv(5)
            assert m is not None
            got.append(bytes(m.data))
        assert got == want and rx.recv(0.05) is None
        st = vbus.stats("cd")
        assert st.corrupted > 0 and st.duplicated > 0
        vbus.configure("cd", faults=None)
        assert vbus.stats("cd").faults is None
    finally:
        tx.shutdown()
        rx.shutdown()


def test_timing_fidelity_serializes_and_arbitrates_by_id(vdir: Path) -> None:
    ids = [0x700, 0x600, 0x500, 0x400, 0x300, 0x200]
    txs = [can.Bus(interface="exovcan", channel="rt") for _ in ids]  # one node per id
    rx = can.Bus(interface="exovcan", channel="rt")
    try:
        timing = vbus.TimingConfig(bitrate=20_000, data_bitrate=20_000, realtime=True)
        vbus.configure("rt", timing=timing)
        for tx, fid in zip(txs, ids, strict=True):  # all queued before the first frame ends
            tx.send(can.Message(arbitration_id=fid, is_extended_id=False, data=bytes(8)))
        # queued behind 0x200 in that node's FIFO: competes only once 0x200 is sent
        txs[-1].send(can.Message(arbitration_id=0x100, is_extended_id=False, data=bytes(8)))
        got = [rx.recv(5) for _ in range(len(ids) + 1)]
        assert all(m is not None for m in got)
        order = [m.arbitration_id for m in got if m is not None]
        # 0x700 had the bus first; then the lowest pending id wins each arbitration
        assert order == [0x700, 0x200, 0x100, 0x300, 0x400, 0x500, 0x600]
        stamps = [m.timestamp for m in got if m is not None]
        t8 = frame_time_s(8, fd=False, bitrate=20_000)
        gaps = [b - a for a, b in itertools.pairwise(stamps)]
        assert all(g >= t8 * 0.999 for g in gaps)  # simulated end-of-frame times
        st = vbus.stats("rt")
        assert st.timing.realtime and st.max_queue_delay_s >= 4 * t8 * 0.999
    finally:
        for tx in txs:
            tx.shutdown()
        rx.shutdown()


def test_broker_autostart_race_starts_one_broker(vdir: Path) -> None:
    start_at = time.time() + 2.0
    outs = [vdir / f"open{i}.json" for i in range(4)]
    procs = [_spawn("open", o, start_at=start_at, hold_s=2.0) for o in outs]
    _join(procs)
    infos = {json.loads(o.read_text())["info"] for o in outs}
    assert len(infos) == 1, infos  # the same broker pid for every client
    log = (vdir / LOG_NAME).read_text()
    assert log.count("serving") == 1


def test_broker_exits_after_last_client(vdir: Path) -> None:
    bus = can.Bus(interface="exovcan", channel="x")
    pid = vbus.broker_pid(vdir)
    assert pid is not None and pid > 0 and not _gone(pid)
    bus2 = can.Bus(interface="exovcan", channel="y")
    bus.shutdown()
    time.sleep(0.5)  # more than the grace period: one client is still there
    assert not _gone(pid)
    bus2.shutdown()
    assert _wait(lambda: _gone(pid), 15)
    assert vbus.broker_pid(vdir) is None
    assert not (vdir / "broker.sock").exists()
    assert "exiting" in (vdir / LOG_NAME).read_text()


def test_open_bus_auto_falls_back_to_exovcan(vdir: Path, caplog: pytest.LogCaptureFixture) -> None:
    with caplog.at_level(logging.INFO, logger="exo_hil.can.bus"):
        bus = open_bus("vcan0")
    try:
        assert type(bus).__name__ == "ExoVirtualBus"
        assert [r.message for r in caplog.records] == [
            "no SocketCAN interface 'vcan0' on this kernel: using exovcan 'vcan0'"
        ]
    finally:
        bus.shutdown()


@pytest.mark.skipif(os.path.exists("/sys/class/net/vcan0"), reason="host has real vcan0")
def test_open_bus_wraps_errors() -> None:
    with pytest.raises(BusError, match=r"interface 'socketcan', channel 'vcan0'") as info:
        open_bus("vcan0", interface="socketcan")
    assert "\n" not in str(info.value) and isinstance(info.value, OSError)
    with pytest.raises(BusError, match="interface 'nosuchbus'"):
        open_bus("vcan0", interface="nosuchbus")


def test_python_can_logger_tool_works_with_exovcan(vdir: Path) -> None:
    log = vdir / "out.log"
    env = dict(os.environ)
    proc = subprocess.Popen(
        [sys.executable, "-m", "can.logger", "-i", "exovcan", "-c", "vcan0", "-f", str(log)],
        stdin=subprocess.DEVNULL,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        env=env,
    )
    try:
        assert _wait(lambda: vbus.stats("vcan0").clients == 1, 30)
        with can.Bus(interface="exovcan", channel="vcan0") as bus:
            for i in range(5):
                bus.send(
                    can.Message(arbitration_id=0x181 + i, is_extended_id=False, data=bytes([i] * 8))
                )
            assert _wait(lambda: log.exists() and log.read_text().count("vcan0") >= 0, 5)
            time.sleep(0.3)
    finally:
        proc.send_signal(signal.SIGINT)
        try:
            proc.communicate(timeout=20)
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.wait()
    text = log.read_text()
    assert text.count("#") == 5 and "185#0404040404040404" in text


def test_configure_rejects_bad_values() -> None:
    with pytest.raises(ValueError, match="probability"):
        vbus.FaultConfig(drop=1.5)
    with pytest.raises(ValueError, match="bit rates"):
        vbus.TimingConfig(bitrate=0)
    assert vbus.node_tx_ids(3) == frozenset({0x083, 0x183, 0x583, 0x703})


def test_latency_keeps_order_and_counts(vdir: Path) -> None:
    tx = can.Bus(interface="exovcan", channel="lat")
    rx = can.Bus(interface="exovcan", channel="lat")
    try:
        vbus.configure(
            "lat", faults=vbus.FaultConfig(seed=3, latency_s=0.02, jitter_s=0.02), reset_stats=True
        )
        for i in range(50):
            tx.send(can.Message(arbitration_id=0x181, is_extended_id=False, data=bytes([i])))
        got = [rx.recv(5) for _ in range(50)]
        assert [m.data[0] for m in got if m is not None] == list(range(50))
        st = vbus.stats("lat")
        assert st.frames == 50 and st.delivered == 50 and st.faults is not None
        assert st.faults.latency_s == 0.02
        # a frame that is too long for CAN FD is ignored by the broker, not relayed
        sock = tx._sock
        assert sock is not None
        sock.send(bytes([1, 0]) + bytes(13) + bytes(65))
        tx.send(can.Message(arbitration_id=0x182, is_extended_id=False, data=b"ok"))
        m = rx.recv(5)
        assert m is not None and m.arbitration_id == 0x182
    finally:
        tx.shutdown()
        rx.shutdown()


def test_a_rendezvous_path_too_long_for_a_socket_is_named(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    deep = tmp_path / ("d" * (120 - len(str(tmp_path))))
    monkeypatch.setenv("EXOHIL_VBUS_DIR", str(deep))
    start = time.monotonic()
    with pytest.raises(BusError, match=r"more than a Unix socket takes \(107\)"):
        can.Bus(interface="exovcan", channel="long")
    assert time.monotonic() - start < 2.0  # at once, not after the 10 s connect timeout


def test_a_bus_opened_without_fd_receives_no_fd_frame(vdir: Path) -> None:
    """As SocketCAN: a socket that did not enable CAN FD never sees an FD frame."""
    fd_bus = can.Bus(interface="exovcan", channel="fdmix", fd=True)
    classic = can.Bus(interface="exovcan", channel="fdmix", fd=False)
    fd_peer = can.Bus(interface="exovcan", channel="fdmix", fd=True)
    try:
        frames = [
            can.Message(arbitration_id=0x181, is_extended_id=False, data=b"c1"),
            can.Message(arbitration_id=0x182, is_extended_id=False, data=bytes(12), is_fd=True),
            can.Message(arbitration_id=0x183, is_extended_id=False, data=bytes(8), is_fd=True),
            can.Message(arbitration_id=0x184, is_extended_id=False, data=b"c2"),
        ]
        fd_bus.send(frames[0])
        fd_bus.send(frames[1])
        fd_bus.send_batch(frames[2:])
        got = [classic.recv(2) for _ in range(2)]
        assert [m.arbitration_id for m in got if m is not None] == [0x181, 0x184]
        assert all(m is not None and not m.is_fd for m in got)
        assert classic.recv(0.2) is None  # the FD frames never arrive
        peer = [fd_peer.recv(2) for _ in range(4)]
        assert [m.arbitration_id for m in peer if m is not None] == [0x181, 0x182, 0x183, 0x184]
        st = vbus.stats("fdmix")
        assert st.frames == 4 and st.delivered == 2 * 4 - 2  # fd_peer 4, classic 2
    finally:
        for bus in (fd_bus, classic, fd_peer):
            bus.shutdown()


def _raw_control(request: bytes) -> dict[str, object]:
    """Send one raw control packet to the broker (no client-side checks); its reply."""
    from exo_hil.can.vbus import protocol

    sock, _ = protocol.connect({"op": "hello", "role": "control"})
    try:
        sock.send(request)
        return protocol.recv_json(sock, 10.0)
    finally:
        sock.close()


@pytest.mark.parametrize(
    ("request_json", "error"),
    [
        ('{"op":"configure","channel":"v","timing":{"bitrate":NaN}}', "bitrate"),
        ('{"op":"configure","channel":"v","timing":{"bitrate":Infinity}}', "bitrate"),
        ('{"op":"configure","channel":"v","timing":{"bitrate":1e308}}', "bitrate"),
        ('{"op":"configure","channel":"v","timing":{"data_bitrate":-5}}', "data_bitrate"),
        ('{"op":"configure","channel":"v","timing":{"realtime":"yes"}}', "realtime"),
        ('{"op":"configure","channel":"v","timing":{"bogus":1}}', "unknown key"),
        ('{"op":"configure","channel":"v","timing":[1]}', "JSON object"),
        ('{"op":"configure","channel":"v","faults":{"latency_s":NaN}}', "latency_s"),
        ('{"op":"configure","channel":"v","faults":{"latency_s":Infinity}}', "latency_s"),
        ('{"op":"configure","channel":"v","faults":{"latency_s":1e308}}', "latency_s"),
        ('{"op":"configure","channel":"v","faults":{"jitter_s":-Infinity}}', "jitter_s"),
        ('{"op":"configure","channel":"v","faults":{"drop":NaN}}', "drop"),
        ('{"op":"configure","channel":"v","faults":{"corrupt":Infinity}}', "corrupt"),
        ('{"op":"configure","channel":"v","faults":{"seed":1.5}}', "seed"),
        ('{"op":"configure","channel":"v","faults":{"seed":NaN}}', "seed"),
        ('{"op":"configure","channel":"v","faults":{"silence_ids":["x"]}}', "silence_ids"),
        ('{"op":"configure","channel":"v","faults":{"silence_nodes":[1e308]}}', "silence_nodes"),
        ('{"op":"configure","channel":"v","faults":{"silence_nodes":5}}', "silence_nodes"),
        ('{"op":"configure","channel":"v","faults":"drop"}', "JSON object"),
        ('{"op":"configure","channel":{"a":1}}', "channel"),
        ('{"op":"stats"}', "KeyError"),
        ("{not json", "JSONDecodeError"),
    ],
)
def test_the_broker_answers_a_bad_request_with_an_error(
    vdir: Path, request_json: str, error: str
) -> None:
    keep = can.Bus(interface="exovcan", channel="v")  # the broker outlives each request
    try:
        pid = vbus.broker_pid(vdir)
        reply = _raw_control(request_json.encode())
        assert reply["ok"] is False and error in str(reply["error"]), reply
        assert "\n" not in str(reply["error"])
        # still alive and unchanged: the channel keeps its defaults and relays frames
        assert vbus.broker_pid(vdir) == pid
        st = vbus.stats("v")
        assert st.faults is None and st.timing == vbus.TimingConfig()
        with can.Bus(interface="exovcan", channel="v") as rx:
            keep.send(can.Message(arbitration_id=0x181, is_extended_id=False, data=b"ok"))
            m = rx.recv(2)
            assert m is not None and m.data == b"ok"
    finally:
        keep.shutdown()


@pytest.mark.parametrize("value", ["nan", "inf", "-inf", "1e308", "-1", "soon"])
def test_a_bad_grace_period_is_refused_with_an_error(
    vdir: Path, monkeypatch: pytest.MonkeyPatch, value: str
) -> None:
    monkeypatch.setenv("EXOHIL_VBUS_GRACE_S", value)
    with pytest.raises(BusError, match=r"EXOHIL_VBUS_GRACE_S: .*expected seconds in \[0, 3600\]"):
        can.Bus(interface="exovcan", channel="g")
    assert vbus.broker_pid(vdir) is None  # no broker was started with it
    proc = subprocess.run(
        [sys.executable, "-m", "exo_hil.can.vbus.broker", "--dir", str(vdir), f"--grace={value}"],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert proc.returncode == 2 and "expected seconds in [0, 3600]" in proc.stderr
    assert "Traceback" not in proc.stderr


@pytest.mark.parametrize(
    ("kwargs", "error"),
    [
        ({"latency_s": float("nan")}, "latency_s"),
        ({"latency_s": float("inf")}, "latency_s"),
        ({"jitter_s": 1e308}, "jitter_s"),
        ({"drop": float("nan")}, "drop"),
        ({"seed": 0.5}, "seed"),
        ({"silence_ids": [0x2000_0000]}, "silence_ids"),
        ({"silence_nodes": [0]}, "silence_nodes"),
    ],
)
def test_fault_config_refuses_non_finite_and_huge_values(
    kwargs: dict[str, object], error: str
) -> None:
    with pytest.raises(ValueError, match=error):
        vbus.FaultConfig(**kwargs)  # type: ignore[arg-type]


@pytest.mark.parametrize("bitrate", [float("nan"), float("inf"), 1e308, 10**12, 0, True, 500])
def test_timing_config_refuses_non_finite_and_huge_bit_rates(bitrate: object) -> None:
    with pytest.raises(ValueError, match="bitrate"):
        vbus.TimingConfig(bitrate=bitrate)  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="data_bitrate"):
        vbus.TimingConfig(data_bitrate=bitrate)  # type: ignore[arg-type]


def test_a_dead_broker_fails_the_bus_at_its_next_wait(vdir: Path) -> None:
    """Frames could still pass through the ring, but without its broker the bus has no
    membership and no settings: a wait ends in CanOperationError, as SocketCAN's does
    when the adapter goes away."""
    a = can.Bus(interface="exovcan", channel="dead")
    b = can.Bus(interface="exovcan", channel="dead")
    try:
        pid = vbus.broker_pid(vdir)
        assert pid is not None and pid > 0
        a.send(can.Message(arbitration_id=0x181, is_extended_id=False, data=b"x"))
        m = b.recv(2)
        assert m is not None and m.data == b"x"  # alive: the broker socket woke nothing
        assert b.recv(0.05) is None
        os.kill(pid, signal.SIGKILL)
        assert _wait(lambda: _gone(pid), 10)
        with pytest.raises(can.CanOperationError, match="broker closed the connection"):
            b.recv(2)
    finally:
        a.shutdown()
        b.shutdown()


@settings(max_examples=300, deadline=None)
@given(
    flags=st.integers(0, 127),
    arb=st.integers(0, (1 << 29) - 1),
    dlc=st.integers(0, 15),
    ts=st.floats(allow_nan=False, allow_infinity=False),
    data=st.binary(max_size=64),
    channel=st.text(max_size=12),
    is_rx=st.booleans(),
)
def test_property_a_received_frame_is_python_cans_message_slot_for_slot(
    flags: int, arb: int, dlc: int, ts: float, data: bytes, channel: str, is_rx: bool
) -> None:
    """The ring's frames become ``can.Message`` without its keyword call: every slot
    python-can has (a new one in an upgrade fails this) holds what its constructor sets."""
    from exo_hil.can.vbus.client import received, received_reference

    want = received_reference(flags, arb, dlc, ts, data, channel, is_rx)
    got = received(flags, arb, dlc, ts, data, channel, is_rx)
    slots = [s for s in can.Message.__slots__ if s != "__weakref__"]
    assert {s: getattr(got, s) for s in slots} == {s: getattr(want, s) for s in slots}
    assert type(got.data) is bytearray
