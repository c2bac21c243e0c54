"""A client process for the exovcan multi-process tests (not a test module).

Usage: python vbus_peer.py ROLE OUT.json [options as JSON]

Roles:
- ``peer``: wait for ``n_clients`` on the channel, send ``count`` frames (data =
  sender index, sequence number), receive ``expect`` frames; write what it got.
- ``listen``: receive ``expect`` frames; write them.
- ``send``: wait for ``n_clients``, send ``count`` frames cycling over ``ids``.
- ``open``: at wall-clock time ``start_at`` open the bus; write the broker pid.
"""

from __future__ import annotations

import json
import struct
import sys
import time

import can

from exo_hil.can import vbus

REC = struct.Struct("<HI")


def wait_clients(channel: str, n: int, timeout: float = 30.0) -> None:
    deadline = time.monotonic() + timeout
    while vbus.stats(channel).clients < n:
        if time.monotonic() > deadline:
            raise SystemExit(f"only {vbus.stats(channel).clients} of {n} clients")
        time.sleep(0.01)


def receive(bus: can.BusABC, expect: int, idle_s: float = 10.0) -> list[list[int]]:
    got: list[list[int]] = []
    while len(got) < expect:
        msg = bus.recv(idle_s)
        if msg is None:
            break
        sender, seq = REC.unpack_from(msg.data)
        got.append([msg.arbitration_id, sender, seq])
    return got


def main() -> None:
    role, out = sys.argv[1], sys.argv[2]
    opt = json.loads(sys.argv[3]) if len(sys.argv) > 3 else {}
    channel = opt.get("channel", "vcan0")
    result: dict[str, object] = {}
    if role == "open":
        while time.time() < opt["start_at"]:
            time.sleep(0.0005)
        bus = can.Bus(interface="exovcan", channel=channel)
        result["info"] = bus.channel_info
        time.sleep(opt.get("hold_s", 0.5))
        bus.shutdown()
    elif role in ("peer", "send", "listen"):
        bus = can.Bus(interface="exovcan", channel=channel)
        if role != "listen":
            wait_clients(channel, opt["n_clients"])
            me = opt.get("index", 0)
            ids = opt.get("ids", [0x100 + me])
            count = opt["count"]
            # Interleave sending and receiving so no queue grows without bound.
            got: list[list[int]] = []
            for seq in range(count):
                fid = ids[seq % len(ids)]
                bus.send(
                    can.Message(
                        arbitration_id=fid, is_extended_id=False, data=REC.pack(me, seq) + bytes(2)
                    )
                )
                if role == "peer":
                    while True:
                        m = bus.recv(0)
                        if m is None:
                            break
                        got.append([m.arbitration_id, *REC.unpack_from(m.data)])
            if role == "peer":
                got += receive(bus, opt["expect"] - len(got))
                result["got"] = got
            else:
                time.sleep(opt.get("linger_s", 0.5))
        else:
            result["got"] = receive(bus, opt["expect"])
        bus.shutdown()
    with open(out, "w") as f:
        json.dump(result, f)


if __name__ == "__main__":
    main()
