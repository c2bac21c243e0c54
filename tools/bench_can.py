#!/usr/bin/env python3
"""Benchmark of the CAN layer: codec speed and the exovcan virtual bus.

Prints a table: encode/decode µs per frame for our precompiled path and cantools
strict (same run, same messages); the MAC's cost per control cycle on the master and
the drives (SecOC, issue #21) against the same cycle without it; cross-process
round trip (controller -> echo process -> controller) median and p99; sustained
one-way throughput between two processes with a loss/order check. Uses a private EXOHIL_VBUS_DIR.

    .venv/bin/python tools/bench_can.py [--frames 50000] [--round-trips 5000] [--codec-only]
        [--cpu-time]
"""

from __future__ import annotations

import argparse
import os
import shutil
import statistics
import struct
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from functools import partial

import can

from exo_hil.can.codec import Codec
from exo_hil.can.messages import (
    ControlWord,
    DriveState,
    DriveStatus,
    FaultBits,
    Message,
    Sync,
    TorqueCommand,
    TorqueSetpoint,
)

SEQ = struct.Struct("<I")

ECHO = r"""
import can, sys
bus = can.Bus(interface="exovcan", channel=sys.argv[1])
print("ready", flush=True)
while True:
    m = bus.recv(10)
    if m is None or m.arbitration_id == 0x7FF:
        break
    bus.send(can.Message(arbitration_id=m.arbitration_id + 1, is_extended_id=False,
                         data=m.data, is_fd=m.is_fd, bitrate_switch=m.bitrate_switch))
bus.shutdown()
"""

BLAST = r"""
import can, struct, sys, time
from exo_hil.can import vbus
ch, n = sys.argv[1], int(sys.argv[2])
bus = can.Bus(interface="exovcan", channel=ch)
while vbus.stats(ch).clients < 2:
    time.sleep(0.01)
pack = struct.Struct("<I").pack
pad = bytes(4)
for i in range(n):
    bus.send(can.Message(arbitration_id=0x181, is_extended_id=False, data=pack(i) + pad))
time.sleep(0.5)
bus.shutdown()
"""


def per_call_us(
    fn: Callable[[], object],
    clock: Callable[[], float] = time.perf_counter,
    seconds: float = 0.4,
    repeats: int = 7,
) -> float:
    """Median over ``repeats`` timed loops of the µs per call (loops of ~seconds/4).

    ``clock``: wall time, or ``time.process_time`` (``--cpu-time``), which the other
    load of a shared machine disturbs less.
    """
    n = 64
    while True:
        t = clock()
        for _ in range(n):
            fn()
        dt = clock() - t
        if dt > seconds / 4:
            break
        n *= 2
    runs = []
    for _ in range(repeats):
        t = clock()
        for _ in range(n):
            fn()
        runs.append((clock() - t) / n)
    return statistics.median(runs) * 1e6


#: Targets of the precompiled path, µs per frame (encode, decode), FD profile.
TARGETS_US = {"Sync": 3.0, "TorqueCommand (5 joints)": 8.0, "DriveStatus": 4.0}


def codec_rows(clock: Callable[[], float] = time.perf_counter) -> list[tuple[str, ...]]:
    rows: list[tuple[str, ...]] = []
    cases: list[tuple[str, str, Message]] = []
    setpoints = tuple(TorqueSetpoint(n, 0.02 * n, ControlWord.ENABLE) for n in range(1, 6))
    status = DriveStatus(3, 0.5, -1.25, 2.5, DriveState.ENABLED, FaultBits.NONE, 7, 8)
    for dbc in ("exo.dbc", "exo_classic.dbc"):
        cases += [
            (dbc, "Sync", Sync(3)),
            (dbc, "TorqueCommand (5 joints)", TorqueCommand(3, setpoints)),
            (dbc, "DriveStatus", status),
        ]
    codecs = {d: Codec.load(d) for d in ("exo.dbc", "exo_classic.dbc")}
    for dbc, name, msg in cases:
        c = codecs[dbc]
        frames = c.encode(msg)
        nf = len(frames)
        enc = per_call_us(partial(c.encode, msg), clock) / nf
        enc_ref = per_call_us(partial(c.encode_reference, msg), clock) / nf
        f0 = frames[0]
        dec = per_call_us(partial(c.decode, f0), clock)
        dec_ref = per_call_us(partial(c.decode_reference, f0), clock)
        dbm = c.database.get_message_by_frame_id(f0.arbitration_id)
        sig = dbm.decode(bytes(f0.data), decode_choices=False)
        raw_enc = per_call_us(partial(dbm.encode, sig, strict=True), clock)
        raw_dec = per_call_us(partial(dbm.decode, bytes(f0.data)), clock)
        target = TARGETS_US.get(name) if dbc == "exo.dbc" else None
        verdict = "-"
        if target is not None:
            ok = enc <= target and dec <= target
            verdict = f"<= {target:g} {'OK' if ok else 'MISSED'}"
        rows.append(
            (
                f"{dbc}: {name}",
                f"{len(f0.data)}x{nf}",
                f"{enc:.1f}",
                f"{enc_ref:.1f}",
                f"{dec:.1f}",
                f"{dec_ref:.1f}",
                f"{raw_enc:.1f}",
                f"{raw_dec:.1f}",
                f"{enc_ref / enc:.1f}x / {dec_ref / dec:.1f}x",
                verdict,
            )
        )
    # one FD control cycle as the runtime does it: encode SYNC + command, decode 5 statuses
    c = codecs["exo.dbc"]
    stats = [
        c.encode(DriveStatus(n, 0.5, -1.25, 2.5, DriveState.ENABLED, FaultBits.NONE, 7, 8))[0]
        for n in range(1, 6)
    ]
    cmd = TorqueCommand(3, setpoints)

    def cycle(encode: Callable[[Message], object], decode: Callable[[can.Message], object]) -> None:
        encode(Sync(3))
        encode(cmd)
        for f in stats:
            decode(f)

    ours = per_call_us(lambda: cycle(c.encode, c.decode), clock)
    ref = per_call_us(lambda: cycle(c.encode_reference, c.decode_reference), clock)
    rows.append(
        (
            "exo.dbc: one cycle (2 enc + 5 dec)",
            "7 frames",
            f"{ours:.1f}",
            f"{ref:.1f}",
            "-",
            "-",
            "-",
            "-",
            f"{ref / ours:.1f}x",
            "-",
        )
    )
    return rows


#: target of the MAC's cost per control cycle (5 joints), each side, µs
MAC_TARGET_US = 10.0


def mac_rows(clock: Callable[[], float] = time.perf_counter) -> list[tuple[str, str, str]]:
    """The MAC's cost per cycle on both sides, against the same cycle without it.

    Master: encode SYNC + the 5-joint command, then seal both (MAC + CRC again); drives:
    verify both (the virtual exoskeleton checks a broadcast frame once for all drives).
    Also the primitive alone: HMAC-SHA256 (stdlib), and AES-CMAC where the
    ``cryptography`` package is installed, over the same 28-byte input.
    """
    import hmac

    from exo_hil.can.secoc import Sealer, Verifier, keyed_hmac

    c = Codec.load("exo.dbc")
    key = bytes(range(32))
    sealer = Sealer(c, key)
    verifier = Verifier(c, key)
    verifier.join(1, sealer.new_session())
    verifier.window = 1 << 30  # the benchmark replays one frame: measure the MAC only
    setpoints = tuple(TorqueSetpoint(n, 0.02 * n, ControlWord.ENABLE) for n in range(1, 6))
    cmd = TorqueCommand(3, setpoints)
    sync = Sync(3)
    frames = [*c.encode(sync), *c.encode(cmd)]
    for f in frames:
        sealer.seal(f, 3)

    def plain() -> None:
        c.encode(sync)
        c.encode(cmd)

    def sealed() -> None:
        for f in (*c.encode(sync), *c.encode(cmd)):
            sealer.seal(f, 3)

    def verify() -> None:
        for f in frames:
            verifier._last.clear()
            verifier.verify(f, 3)

    base = per_call_us(plain, clock)
    master = per_call_us(sealed, clock) - base
    drives = per_call_us(verify, clock)
    msg = bytes(28)
    ks = bytes(32)
    wrapper = hmac.new(ks, digestmod="sha256")  # the key absorbed once, then copied
    keyed = keyed_hmac(ks)  # as secoc does: OpenSSL's HMAC object itself, copied

    def hmac_one_shot() -> bytes:  # what secoc did before: the key hashed anew each time
        return hmac.digest(ks, msg, "sha256")[:8]

    def hmac_wrapper_copied() -> bytes:
        h = wrapper.copy()
        h.update(msg)
        return h.digest()[:8]

    def hmac_copied() -> bytes:
        h = keyed.copy()
        h.update(msg)
        return h.digest()[:8]

    one_shot_us = per_call_us(hmac_one_shot, clock)
    wrapper_us = per_call_us(hmac_wrapper_copied, clock)
    copied_us = per_call_us(hmac_copied, clock)
    rows = [
        ("HMAC-SHA256 of 28 bytes, one-shot hmac.digest", f"{one_shot_us:.2f}", "baseline"),
        (
            "HMAC-SHA256 of 28 bytes, hmac.HMAC copied",
            f"{wrapper_us:.2f}",
            f"{one_shot_us / wrapper_us:.2f}x faster",
        ),
        (
            "HMAC-SHA256 of 28 bytes, OpenSSL copy (secoc)",
            f"{copied_us:.2f}",
            f"{one_shot_us / copied_us:.2f}x faster",
        ),
    ]
    try:
        from cryptography.hazmat.primitives.ciphers import algorithms
        from cryptography.hazmat.primitives.cmac import CMAC

        keyed_cmac = CMAC(algorithms.AES(ks[:16]))

        def cmac() -> bytes:
            m = keyed_cmac.copy()
            m.update(msg)
            return m.finalize()[:8]

        cmac_us = f"{per_call_us(cmac, clock):.2f}"
        rows.append(("AES-128-CMAC, one 28-byte MAC (cryptography)", cmac_us, "-"))
    except ImportError:
        rows.append(("AES-128-CMAC (cryptography)", "not installed", "-"))

    def verdict(us: float) -> str:
        return f"<= {MAC_TARGET_US:g} {'OK' if us <= MAC_TARGET_US else 'MISSED'}"

    rows += [
        ("cycle without MACs: encode SYNC + command", f"{base:.2f}", "baseline"),
        ("master: seal SYNC + command (MAC, CRC)", f"{master:.2f}", verdict(master)),
        ("drives: verify SYNC + command", f"{drives:.2f}", verdict(drives)),
    ]
    return rows


def received_rows(clock: Callable[[], float] = time.perf_counter) -> tuple[float, float]:
    """(keyword constructor, :func:`~exo_hil.can.vbus.client.received`) µs per frame:
    how the receiving side of ``exovcan`` makes a ``can.Message`` of a ring entry (a
    24-byte CAN FD status)."""
    from exo_hil.can.vbus.client import received, received_reference
    from exo_hil.can.vbus.protocol import F_BRS, F_FD

    flags, data = F_FD | F_BRS, bytes(range(24))

    def keywords() -> can.Message:
        return received_reference(flags, 0x181, 14, 1.0, data, "vcan0", True)

    def fast() -> can.Message:
        return received(flags, 0x181, 14, 1.0, data, "vcan0", True)

    return per_call_us(keywords, clock), per_call_us(fast, clock)


def round_trip(channel: str, n: int) -> tuple[float, float, int]:
    echo = subprocess.Popen(
        [sys.executable, "-c", ECHO, channel],
        stdin=subprocess.DEVNULL,
        stdout=subprocess.PIPE,
        stderr=subprocess.DEVNULL,
    )
    try:
        assert echo.stdout is not None
        echo.stdout.readline()
        bus = can.Bus(interface="exovcan", channel=channel)
        rtts = []
        lost = 0
        for i in range(n + 200):
            msg = can.Message(
                arbitration_id=0x100, is_extended_id=False, data=SEQ.pack(i) + bytes(4)
            )
            t = time.perf_counter()
            bus.send(msg)
            reply = bus.recv(1.0)
            dt = time.perf_counter() - t
            if reply is None or SEQ.unpack_from(reply.data)[0] != i:
                lost += 1
                continue
            if i >= 200:  # warm-up
                rtts.append(dt)
        bus.send(can.Message(arbitration_id=0x7FF, is_extended_id=False))
        bus.shutdown()
        echo.wait(10)
    finally:
        if echo.poll() is None:
            echo.kill()
            echo.wait()
    rtts.sort()
    return statistics.median(rtts) * 1e6, rtts[int(0.99 * (len(rtts) - 1))] * 1e6, lost


def throughput(channel: str, n: int) -> tuple[float, int, int, int]:
    bus = can.Bus(interface="exovcan", channel=channel)
    proc = subprocess.Popen(
        [sys.executable, "-c", BLAST, channel, str(n)],
        stdin=subprocess.DEVNULL,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    try:
        got = 0
        out_of_order = 0
        expect = 0
        first = last = 0.0
        while got < n:
            m = bus.recv(5.0)
            if m is None:
                break
            now = time.perf_counter()
            if got == 0:
                first = now
            last = now
            seq = SEQ.unpack_from(m.data)[0]
            if seq != expect:
                out_of_order += 1
            expect = seq + 1
            got += 1
        proc.wait(30)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        bus.shutdown()
    rate = (got - 1) / (last - first) if got > 1 and last > first else 0.0
    return rate, got, n - got, out_of_order


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--frames", type=int, default=50_000, help="frames for the throughput run")
    p.add_argument("--round-trips", type=int, default=5_000)
    p.add_argument("--codec-only", action="store_true", help="skip the virtual-bus part")
    p.add_argument(
        "--cpu-time", action="store_true", help="time the codec in process CPU time, not wall"
    )
    args = p.parse_args()
    tmp = tempfile.mkdtemp(prefix="exobench-", dir="/tmp")
    os.environ["EXOHIL_VBUS_DIR"] = tmp
    os.environ.setdefault("EXOHIL_VBUS_GRACE_S", "0.5")
    try:
        print(
            f"python {sys.version.split()[0]}, python-can {can.__version__}, "
            f"{os.cpu_count()} CPUs, load avg {os.getloadavg()[0]:.2f}, codec timed in "
            f"{'process CPU' if args.cpu_time else 'wall'} time"
        )
        print()
        head = (
            "codec (µs per frame)",
            "bytes",
            "ours enc",
            "ref enc",
            "ours dec",
            "ref dec",
            "bare cantools enc",
            "bare cantools dec",
            "ref/ours enc / dec",
            "target (ours enc & dec)",
        )
        rows = codec_rows(time.process_time if args.cpu_time else time.perf_counter)
        widths = [max(len(r[i]) for r in [head, *rows]) for i in range(len(head))]
        for r in [head, *rows]:
            print(
                "  ".join(
                    v.ljust(widths[0]) if i == 0 else v.rjust(widths[i]) for i, v in enumerate(r)
                )
            )
        print("ours = precompiled path; ref = the same codec through cantools (strict encode /")
        print("decode + the same CRC, range and enum checks); bare = cantools Message.encode(")
        print("strict=True) / decode alone, without CRC, checks or typed messages. Medians of")
        print("7 loops; on a loaded machine compare columns of one run, not runs.")
        print()
        mrows = mac_rows(time.process_time if args.cpu_time else time.perf_counter)
        print(f"{'MAC per control cycle, 5 joints (µs)':<48} {'value':>12}  target")
        for name, value, target in mrows:
            print(f"{name:<48} {value:>12}  {target}")
        print()
        kw_us, fast_us = received_rows(time.process_time if args.cpu_time else time.perf_counter)
        print(f"{'a ring frame to can.Message (µs per frame)':<48} {'value':>12}")
        print(f"{'can.Message(...) with its keywords':<48} {kw_us:>12.2f}  baseline")
        print(
            f"{'exovcan received() (slots set)':<48} {fast_us:>12.2f}  "
            f"{kw_us / fast_us:.2f}x faster"
        )
        print()
        if args.codec_only:
            return
        med, p99, lost = round_trip("bench-rt", args.round_trips)
        rate, got, missing, disorder = throughput("bench-tp", args.frames)
        print("virtual bus (exovcan, 2 processes)      value        target")
        print(
            f"round trip median                       {med:8.1f} µs  <= 150 µs "
            f"{'OK' if med <= 150 else 'MISSED'}"
        )
        print(f"round trip p99                          {p99:8.1f} µs")
        print(f"round-trip frames lost                  {lost:8d}")
        print(
            f"throughput                              {rate:8.0f} /s  >= 20000 /s "
            f"{'OK' if rate >= 20000 and not missing else 'MISSED'}"
        )
        print(f"throughput frames received / lost / out of order   {got} / {missing} / {disorder}")
    finally:
        time.sleep(1.0)
        shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    main()
