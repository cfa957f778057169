"""The supervisor's J1939 stack (ess.j1939) alone on a SocketCAN interface, in real time, for the
vcan-tier interoperability check with the kernel's J1939 stack and can-utils (j1939_interop.sh).

    python j1939_node.py vcan0 --seconds 4 --faults starter_lockout,et1_stale --ready FILE --json out.json

Sends what the stack sends (Address Claimed, DM1 each second, answers to requests, BAM packets),
with ``time.monotonic`` as the stack's time; creates ``--ready`` once its claim stands (the VM is
slow: the script waits for this instead of sleeping a guess) and runs ``--seconds`` after that;
writes the final address, state and events.
"""

from __future__ import annotations

import argparse
import json
import time

import can

from ess.j1939.lockstep import params, stack


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("channel")
    ap.add_argument("--seconds", type=float, default=4.0)
    ap.add_argument("--faults", default="")
    ap.add_argument("--json", required=True)
    ap.add_argument("--ready", help="file to create once the address claim stands")
    ap.add_argument("--max-wait", type=float, default=120.0, help="give up if the claim has not stood after this many seconds")
    a = ap.parse_args()
    p = params()
    s = stack(p, "supervisor")
    faults = {f for f in a.faults.split(",") if f}
    bus = can.Bus(interface="socketcan", channel=a.channel)
    t0 = time.monotonic()
    events: list[dict] = []
    received: list[dict] = []
    sent = 0

    def send(frames) -> None:
        nonlocal sent
        for f in frames:
            bus.send(can.Message(arbitration_id=f.can_id, data=f.data, is_extended_id=True))
            sent += 1

    try:
        send(s.start(0.0))
        s.set_faults(faults, 0.0)
        t_ready = None
        while True:
            now = time.monotonic() - t0
            if t_ready is None and (s.can_send or now > a.max_wait):
                t_ready = now
                if a.ready:
                    open(a.ready, "w").close()
            if t_ready is not None and now - t_ready >= a.seconds:
                break
            msg = bus.recv(timeout=0.002)
            now = time.monotonic() - t0
            if msg is not None and msg.is_extended_id and not msg.is_error_frame and not msg.is_remote_frame:
                send(s.on_frame(msg.arbitration_id, bytes(msg.data), now))
            send(s.poll(now))
            ev, rx = s.drain()
            events += [{"type": type(e).__name__, **{k: v for k, v in vars(e).items() if isinstance(v, (int, float, str))}} for e in ev]
            received += [{"pgn": r.pgn, "sa": r.sa, "data": r.data.hex()} for r in rx]
    finally:
        bus.shutdown()
    out = {"address": s.address, "source_address": s.source_address, "state": s.state, "frames_sent": sent,
           "dm1": s.store.dm1().hex(), "events": events, "received": received, "rejected": dict(s.rejected)}
    with open(a.json, "w") as fh:
        json.dump(out, fh, indent=1)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
