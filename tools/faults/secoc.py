"""What AUTOSAR SecOC would cost this message set in bus load, computed from the DBC.

SecOC authenticates a PDU with a truncated MAC (CMAC/AES-128 in practice) over the data, the data
ID and a freshness value (FV), and sends the truncated MAC and the FV's low bits with the PDU.
Per protected message (those with ``Crc`` and ``Counter``) it adds ``mac_bits + fv_bits``.  The
classical 8-byte frames here are full or nearly so (:func:`free_bits`), so the authenticator
cannot ride along: either each protected frame is followed by an authenticator frame
(``mac_bits + fv_bits`` rounded up to bytes), or every protected message needs a second frame
for its data.  The frame sizes are :func:`tools.trace.busload.frame_bits` (29-bit, worst-case
stuffing), at the DBC's cycle times.
"""

from __future__ import annotations

import math
from typing import Any

from ess.messages import MessageCodec
from tools.trace.busload import frame_bits, nominal_bus_load


def free_bits(codec: MessageCodec, name: str) -> int:
    md = codec.by_name[name]
    used = sum(s.length for s in md.signals)
    return 8 * md.dlc - used


def secoc_cost(codec: MessageCodec, bitrate: int = 500_000, mac_bits: int = 24, fv_bits: int = 8) -> dict[str, Any]:
    base = nominal_bus_load(codec, bitrate)
    auth_bytes = math.ceil((mac_bits + fv_bits) / 8)
    extra_bits_per_s = 0.0
    extra_fps = 0.0
    per: dict[str, Any] = {}
    for md in codec.by_name.values():
        if not md.protected or md.cycle_time_s <= 0:
            continue
        rate = 1.0 / md.cycle_time_s
        bits = frame_bits(auth_bytes, True, True)
        extra_bits_per_s += bits * rate
        extra_fps += rate
        per[md.name] = {
            "period_ms": md.cycle_time_s * 1e3,
            "free_bits": free_bits(codec, md.name),
            "needs_bits": mac_bits + fv_bits,
            "auth_frame_bits": bits,
            "extra_pct": 100.0 * bits * rate / bitrate,
        }
    extra_pct = 100.0 * extra_bits_per_s / bitrate
    return {
        "bitrate": bitrate,
        "mac_bits": mac_bits,
        "fv_bits": fv_bits,
        "authenticator_bytes": auth_bytes,
        "load_now_pct": base["total_pct"],
        "frames_per_s_now": base["frames_per_s"],
        "extra_pct": extra_pct,
        "extra_frames_per_s": extra_fps,
        "load_with_secoc_pct": base["total_pct"] + extra_pct,
        "messages": per,
    }


def secoc_table(codec: MessageCodec) -> str:
    lines = []
    for mac in (24, 32):
        c = secoc_cost(codec, mac_bits=mac, fv_bits=8)
        lines.append(
            f"SecOC {mac}-bit MAC + 8-bit FV ({c['authenticator_bytes']}-byte authenticator frame after each protected frame): "
            f"{c['load_now_pct']:.1f} % -> {c['load_with_secoc_pct']:.1f} % of {c['bitrate'] // 1000} kbit/s "
            f"(+{c['extra_pct']:.1f} %, +{c['extra_frames_per_s']:.0f} frames/s)"
        )
    c = secoc_cost(codec)
    lines.append("per protected message: free bits in its 8-byte frame (a 24+8-bit authenticator needs 32)")
    for name, m in c["messages"].items():
        lines.append(f"  {name:16s} {m['period_ms']:6.0f} ms  free {m['free_bits']:2d} bits  authenticator frame +{m['extra_pct']:.2f} %")
    return "\n".join(lines)
