"""Receive J1939 messages through the Linux kernel's own J1939 stack (AF_CAN, CAN_J1939 socket,
promiscuous): the kernel reassembles TP.BAM/CMDT itself.  One JSON line per message.

    python j1939_kernel_rx.py vcan0 SECONDS STOP_FILE > rx.jsonl

Ends after SECONDS or as soon as STOP_FILE exists (so the script never kills it mid-line).
"""

from __future__ import annotations

import json
import os
import select
import socket
import sys
import time


def main() -> int:
    iface, seconds, stop = sys.argv[1], float(sys.argv[2]), sys.argv[3]
    s = socket.socket(socket.AF_CAN, socket.SOCK_DGRAM, socket.CAN_J1939)
    # Python names CAN_J1939 and J1939_NO_* but not every option: linux/can.h SOL_CAN_BASE 100 + CAN_J1939 7,
    # linux/can/j1939.h SO_J1939_PROMISC 2
    sol = getattr(socket, "SOL_CAN_J1939", 100 + socket.CAN_J1939)
    s.setsockopt(sol, getattr(socket, "SO_J1939_PROMISC", 2), 1)
    s.setsockopt(socket.SOL_SOCKET, socket.SO_BROADCAST, 1)
    s.bind((iface, socket.J1939_NO_NAME, socket.J1939_NO_PGN, socket.J1939_NO_ADDR))
    end = time.monotonic() + seconds
    while (left := end - time.monotonic()) > 0 and not os.path.exists(stop):
        r, _w, _x = select.select([s], [], [], min(left, 0.2))
        if not r:
            continue
        data, addr = s.recvfrom(2048)
        _ifname, name, pgn, sa = addr
        print(json.dumps({"t": time.monotonic(), "pgn": pgn, "sa": sa, "name": name, "data": data.hex()}), flush=True)
    s.close()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
