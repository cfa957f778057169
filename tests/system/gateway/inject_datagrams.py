"""Send datagrams that are not frames of this host into a udp_multicast CAN group (run it inside
the test's private network namespace; tests/system/test_gateway_hostile_datagrams.py).

    python inject_datagrams.py GROUP PORT DURATION_S PERIOD_S

Cycles through: bytes that are not msgpack; msgpack that is no CAN message (a list, a map with
unknown keys); a message python-can refuses (``check=True``: 9 data bytes on classical CAN);
a datagram cut short; and a well-formed python-can frame whose IP source address is forged
(192.0.2.77, TEST-NET-1: not an address of this namespace; raw socket, root).  Prints one JSON
line with how many of each it sent (at the end, or on SIGTERM)."""

from __future__ import annotations

import json
import signal
import socket
import struct
import sys
import time

import msgpack

GROUP, PORT, DURATION_S, PERIOD_S = sys.argv[1], int(sys.argv[2]), float(sys.argv[3]), float(sys.argv[4])
FORGED_SOURCE = "192.0.2.77"


def frame(arbitration_id: int, data: bytes, **extra: object) -> bytes:
    """python-can's msgpack encoding (can.interfaces.udp_multicast.utils.pack_message)."""
    return msgpack.packb(
        {"timestamp": 0.0, "arbitration_id": arbitration_id, "is_extended_id": True, "is_remote_frame": False, "is_error_frame": False,
         "channel": None, "dlc": len(data), "data": data, "is_fd": False, "bitrate_switch": False, "error_state_indicator": False, **extra},
        use_bin_type=True,
    )  # fmt: skip


def udp_ip_packet(src: str, dst: str, sport: int, dport: int, payload: bytes) -> bytes:
    udp = struct.pack("!HHHH", sport, dport, 8 + len(payload), 0) + payload  # checksum 0: none (IPv4)
    ip = struct.pack("!BBHHHBBH4s4s", 0x45, 0, 20 + len(udp), 0, 0, 1, socket.IPPROTO_UDP, 0, socket.inet_aton(src), socket.inet_aton(dst))
    return ip + udp  # the kernel fills in the header checksum (and the id) with IP_HDRINCL


kinds = {
    "not_msgpack": lambda: b"\xc1\x00garbage, not msgpack",  # 0xc1 is never used in msgpack
    "msgpack_list": lambda: msgpack.packb([1, 2, 3]),
    "msgpack_unknown_keys": lambda: msgpack.packb({"arbitration_id": 0x18FF0010, "colour": "red"}),
    "refused_by_python_can": lambda: frame(0x18FF0010, bytes(9)),  # 9 bytes on classical CAN: check=True refuses
    "cut_short": lambda: frame(0x18FF0010, bytes(8))[:17],
}
udp = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
udp.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_TTL, 0)
raw = socket.socket(socket.AF_INET, socket.SOCK_RAW, socket.IPPROTO_RAW)
raw.setsockopt(socket.IPPROTO_IP, socket.IP_HDRINCL, 1)
sent = {k: 0 for k in (*kinds, "forged_source")}
names = list(sent)
t_end = time.monotonic() + DURATION_S
i = 0
stop = []
signal.signal(signal.SIGTERM, lambda *_: stop.append(1))
while time.monotonic() < t_end and not stop:
    kind = names[i % len(names)]
    if kind == "forged_source":
        # a frame that would otherwise be taken: a plausible identifier, python-can's encoding
        raw.sendto(udp_ip_packet(FORGED_SOURCE, GROUP, 40000, PORT, frame(0x18FF0010, bytes(8))), (GROUP, 0))
    else:
        udp.sendto(kinds[kind](), (GROUP, PORT))
    sent[kind] += 1
    i += 1
    time.sleep(PERIOD_S)
print(json.dumps(sent))
