"""Bus load of a trace or of the DBC message set (as can-utils ``canbusload``).

Worst-case bit count of a classic CAN frame with ``n`` data bytes:

* 29-bit (CAN 2.0B): the stuffable part SOF..CRC is
  1+11+1+1+18+1+2+4+8n+15 = 54+8n bits, at most floor((54+8n-1)/4) stuff
  bits, plus 13 fixed-form bits (CRC delimiter, ACK slot and delimiter, 7 EOF,
  3 intermission): 160 bits for n = 8;
* 11-bit (CAN 2.0A): 1+11+1+1+1+4+8n+15 = 34+8n stuffable bits (135 for n = 8).

Remote frames carry no data field.  ``stuffing=False`` gives the same frame
without stuff bits (the best case, canbusload's default).
"""

from __future__ import annotations

from collections import deque
from collections.abc import Iterable
from dataclasses import dataclass, field
from typing import Any

from ess.j1939.params import J1939Params
from ess.j1939.tp import packets_for
from ess.messages import MessageCodec
from tools.trace.io import DATA, ERROR, Frame
from tools.trace.j1939 import PGN_LABELS, J1939Context
from tools.trace.j1939 import context as j1939_context

FIXED_TAIL_BITS = 13  # CRC delimiter, ACK slot + delimiter, 7 EOF, 3 intermission
ERROR_FRAME_BITS = 12 + 8 + 3  # worst case: superposed error flags (6..12) + delimiter (8) + intermission (3)


def frame_bits(n_bytes: int, extended: bool = True, stuffing: bool = True) -> int:
    """Bits on the wire of one data frame with ``n_bytes`` data bytes."""
    if not 0 <= n_bytes <= 8:
        raise ValueError(f"classic CAN carries 0..8 data bytes, not {n_bytes}")
    stuffable = (54 if extended else 34) + 8 * n_bytes
    stuff = (stuffable - 1) // 4 if stuffing else 0
    return stuffable + stuff + FIXED_TAIL_BITS


def nominal_bus_load(codec: MessageCodec, bitrate: int) -> dict[str, Any]:
    """Bus load of every message at its DBC cycle time (GenMsgCycleTime).

    Returns
    -------
    dict
        ``{"bitrate": ..., "total_pct": worst case, "total_pct_no_stuffing": ...,
        "frames_per_s": ..., "messages": {name: {"period_ms", "bits", "pct", "pct_no_stuffing"}}}``;
        messages without a cycle time are listed with ``pct`` None.
    """
    out: dict[str, Any] = {}
    tot = tot_ns = fps = 0.0
    for md in codec.by_name.values():
        bits = frame_bits(md.dlc, True, True)
        bits_ns = frame_bits(md.dlc, True, False)
        if md.cycle_time_s > 0:
            rate = 1.0 / md.cycle_time_s
            pct = 100.0 * bits * rate / bitrate
            pct_ns = 100.0 * bits_ns * rate / bitrate
            tot += pct
            tot_ns += pct_ns
            fps += rate
        else:
            pct = pct_ns = None
        out[md.name] = {"period_ms": md.cycle_time_s * 1e3 or None, "bits": bits, "pct": pct, "pct_no_stuffing": pct_ns}
    return {"bitrate": bitrate, "total_pct": tot, "total_pct_no_stuffing": tot_ns, "frames_per_s": fps, "messages": out}


@dataclass
class BusLoadReport:
    bitrate: int
    window_s: float
    frames: int = 0
    duration_s: float = 0.0
    bits: int = 0
    bits_no_stuffing: int = 0
    peak_bits: int = 0  # most worst-case bits in any window
    peak_at: float | None = None  # start of that window
    per_id: dict[str, list[int]] = field(default_factory=dict)  # key -> [frames, bits, bits_no_stuffing]

    def pct(self, bits: int) -> float:
        return 100.0 * bits / (self.duration_s * self.bitrate) if self.duration_s > 0 else 0.0

    def to_json(self) -> dict[str, Any]:
        return {
            "bitrate": self.bitrate,
            "frames": self.frames,
            "duration_s": self.duration_s,
            "total_pct": self.pct(self.bits),
            "total_pct_no_stuffing": self.pct(self.bits_no_stuffing),
            "peak_window_s": self.window_s,
            "peak_pct": 100.0 * self.peak_bits / (self.window_s * self.bitrate),
            "peak_at": self.peak_at,
            "messages": {
                k: {"frames": v[0], "pct": self.pct(v[1]), "pct_no_stuffing": self.pct(v[2])} for k, v in self.per_id.items()
            },
        }


def measure_bus_load(frames: Iterable[Frame], codec: MessageCodec, bitrate: int, window_s: float = 0.1) -> BusLoadReport:
    """Per-message and total load of a trace, and the peak in a sliding window.

    The trace's duration is last minus first timestamp plus the mean frame
    spacing (so N frames at period T over (N-1)T give the load of N frames per
    N T, as at the DBC rate).  The peak is the largest number of worst-case bits
    whose frames start within any ``window_s`` interval.
    """
    if window_s <= 0:
        raise ValueError("window_s must be > 0")
    rep = BusLoadReport(bitrate, window_s)
    j = j1939_context(codec)
    names: dict[int, str] = {}  # identifier -> name, filled as frames come (emptied when the claims change)
    version = j.book.version
    bits_cache: dict[tuple[int, bool, int], tuple[int, int]] = {}
    win: deque[tuple[float, int]] = deque()
    win_bits = 0
    first = last = None
    per = rep.per_id
    for ts, fid, ext, kind, dlc, data in frames:
        if first is None:
            first = ts
        last = ts
        key = (min(len(data), 8) if kind == DATA else 0, ext, kind)
        b = bits_cache.get(key)
        if b is None:
            if kind == ERROR:
                b = (ERROR_FRAME_BITS, ERROR_FRAME_BITS)
            else:
                b = (frame_bits(key[0], ext, True), frame_bits(key[0], ext, False))
            bits_cache[key] = b
        name = names.get(fid) if ext and kind == DATA else None
        if name is None:
            if ext and kind == DATA:
                if (fid >> 16) & 0xFF == 0xEE:  # Address Claimed: the senders' addresses change
                    j.book.on_claim(fid & 0xFF, bytes(data), ts, None)
                if j.book.version != version:
                    names.clear()
                    version = j.book.version
                name = names[fid] = _label(fid, j)
            else:
                name = "error frames" if kind == ERROR else (f"0x{fid:08X}" if ext else f"0x{fid:03X}")
        e = per.get(name)
        if e is None:
            e = per[name] = [0, 0, 0]
        e[0] += 1
        e[1] += b[0]
        e[2] += b[1]
        rep.frames += 1
        rep.bits += b[0]
        rep.bits_no_stuffing += b[1]
        win.append((ts, b[0]))
        win_bits += b[0]
        while ts - win[0][0] >= window_s:
            win_bits -= win.popleft()[1]
        if win_bits > rep.peak_bits:
            rep.peak_bits = win_bits
            rep.peak_at = win[0][0]
    if first is not None and last is not None and rep.frames > 1:
        span = last - first
        rep.duration_s = span * rep.frames / (rep.frames - 1)
    return rep


def _label(fid: int, j: J1939Context) -> str:
    """A frame's line in the report: its DBC message (matched by PGN and sender, ``EEC1@3`` from
    another address), its J1939 PGN and sender (``TP.DT@39``), or its hex identifier."""
    m = j.resolver.match(fid)
    if m is not None:
        return m.key
    pgn = (fid >> 8) & 0x3FFFF
    if pgn & 0xFF00 < 0xF000:
        pgn &= 0x3FF00
    label = PGN_LABELS.get(pgn)
    return f"{label}@{fid & 0xFF}" if label else f"0x{fid:08X}"


# --------------------------------------------------------------------------- the J1939 traffic, nominal


def _frames_of(size: int) -> tuple[int, int]:
    """(frames, TP frames) of one message of ``size`` bytes: one frame up to 8 bytes, else a BAM (TP.CM + packets)."""
    return (1, 0) if size <= 8 else (1 + packets_for(size), 1 + packets_for(size))


def _dm_size(n_dtcs: int) -> int:
    """A DM1/DM2 payload of ``n_dtcs`` DTCs (J1939-73): 8 bytes up to one DTC, else 2 + 4 n."""
    return 8 if n_dtcs <= 1 else 2 + 4 * n_dtcs


def nominal_j1939_load(params: J1939Params, bitrate: int, requests_per_s: float = 1.0) -> dict[str, Any]:
    """The bus load the J1939 traffic of both nodes adds (``config/j1939.toml``), worst case.

    Assumptions, each a line of the result (``assumptions``):

    * every DTC of a node's table is active (its DM1 is the largest; a DTC is either active or
      previously active, so its DM2 then holds none) - and the split of the table between active
      and previously active that gives the most frames when DM2 is requested too is taken instead
      when that is larger;
    * DM1 once each ``dm1_period_ms`` from each node, single frame up to one DTC, else TP.BAM
      (TP.CM + ceil(size / 7) TP.DT);
    * a tool requests from each node, ``requests_per_s`` times a second each, every PGN the stack
      answers: Address Claimed, SOFT, CI, DM1, DM2 - the request frame (3 bytes) and the answer
      (by BAM when longer than 8 bytes) are counted;
    * one node's BAM frames go at most one per ``bam_packet_spacing_ms`` (the stack's BamSender):
      TP frames beyond that rate cannot be sent, the node's TP traffic is capped there;
    * the address claims (one Address Claimed per node) go once at start-up: counted as a burst
      (``startup_frames``), not a rate;
    * every frame 8 data bytes except requests (3), worst-case bit stuffing (:func:`frame_bits`).
    """
    t = params.timing
    period_s = t.dm1_period_ms / 1e3
    cap_tp_per_s = 1e3 / t.bam_packet_spacing_ms
    b8 = frame_bits(8)
    b3 = frame_bits(3)
    rows: dict[str, dict[str, Any]] = {}
    total_bits = 0.0
    total_fps = 0.0
    for node in ("plant", "supervisor"):
        n = len(params.dtc_table(node))
        p = params.node(node)
        best: tuple[float, float, int, dict[str, tuple[float, float]]] | None = None
        for active in range(n + 1):
            dm1 = _frames_of(_dm_size(active))
            dm2 = _frames_of(_dm_size(n - active))
            # {what: (frames/s, TP frames/s)} of the answers (8-byte frames)
            parts = {"DM1 periodic": (dm1[0] / period_s, dm1[1] / period_s)}
            if requests_per_s > 0:
                for what, fr in (("AddressClaimed", (1, 0)), ("SOFT", _frames_of(len(p.soft_payload()))), ("CI", _frames_of(len(p.ci_payload()))), ("DM1", dm1), ("DM2", dm2)):
                    parts[f"{what} answer"] = (fr[0] * requests_per_s, fr[1] * requests_per_s)
            tp = sum(v[1] for v in parts.values())
            single = sum(v[0] - v[1] for v in parts.values())
            fps8 = single + min(tp, cap_tp_per_s)
            if best is None or fps8 >= best[0]:  # a tie goes to more active DTCs (the stated case)
                best = (fps8, tp, active, parts)
        assert best is not None
        fps8, tp, active, parts = best
        req_fps = 5 * requests_per_s
        bits = fps8 * b8 + req_fps * b3
        rows[node] = {
            "dtcs_active": active,
            "dtcs_previously_active": n - active,
            "dm1_bytes": _dm_size(active),
            "frames_per_s": fps8 + req_fps,
            "tp_frames_per_s_demanded": tp,
            "tp_frames_per_s": min(tp, cap_tp_per_s),
            "tp_capped": tp > cap_tp_per_s,
            "request_frames_per_s": req_fps,
            "parts_frames_per_s": {k: v[0] for k, v in parts.items()},
            "pct": 100.0 * bits / bitrate,
        }
        total_bits += bits
        total_fps += fps8 + req_fps
    return {
        "bitrate": bitrate,
        "requests_per_s": requests_per_s,
        "nodes": rows,
        "startup_frames": 2,
        "frames_per_s": total_fps,
        "total_pct": 100.0 * total_bits / bitrate,
        "assumptions": [
            "every DTC of each node's table active (or the active/previously-active split that gives the most frames with DM2 requested)",
            f"DM1 every {t.dm1_period_ms:.0f} ms from each node; single frame up to one DTC, else TP.BAM (TP.CM + ceil(size/7) TP.DT)",
            f"{requests_per_s:g} request(s)/s to each node for each of Address Claimed, SOFT, CI, DM1, DM2 (request 3 bytes + answer)",
            f"a node's TP frames capped at one per {t.bam_packet_spacing_ms:.0f} ms (the BAM packet spacing)",
            "Address Claimed once per node at start-up (a burst of 2 frames, not a rate)",
            "worst-case bit stuffing; 8 data bytes a frame, 3 for a request",
        ],
    }


def format_busload(rep: BusLoadReport) -> str:
    j = rep.to_json()
    lines = [
        f"{rep.frames} frames over {rep.duration_s:.3f} s at {rep.bitrate} bit/s",
        f"{'message':<22} {'frames':>9} {'load %':>8} {'no-stuff %':>10}",
    ]
    for k, v in sorted(j["messages"].items(), key=lambda kv: -kv[1]["pct"]):
        lines.append(f"{k:<22} {v['frames']:>9} {v['pct']:>8.2f} {v['pct_no_stuffing']:>10.2f}")
    lines.append(f"{'total':<22} {rep.frames:>9} {j['total_pct']:>8.2f} {j['total_pct_no_stuffing']:>10.2f}")
    lines.append(f"peak {j['peak_pct']:.2f} % (worst-case stuffing) in a {rep.window_s * 1e3:.0f} ms window starting at {rep.peak_at}")
    return "\n".join(lines)


def format_nominal(nom: dict[str, Any]) -> str:
    lines = [f"DBC message set at its cycle times, {nom['bitrate']} bit/s", f"{'message':<22} {'period ms':>9} {'bits':>5} {'load %':>8} {'no-stuff %':>10}"]
    for k, v in nom["messages"].items():
        if v["pct"] is None:
            lines.append(f"{k:<22} {'-':>9} {v['bits']:>5} {'-':>8} {'-':>10}")
        else:
            lines.append(f"{k:<22} {v['period_ms']:>9.0f} {v['bits']:>5} {v['pct']:>8.2f} {v['pct_no_stuffing']:>10.2f}")
    lines.append(f"{'total':<22} {'':>9} {'':>5} {nom['total_pct']:>8.2f} {nom['total_pct_no_stuffing']:>10.2f}  ({nom['frames_per_s']:.0f} frames/s)")
    j = nom.get("j1939")
    if j:
        lines.append("")
        lines.append(f"J1939 traffic of both nodes (config/j1939.toml), worst case, {j['bitrate']} bit/s")
        lines.append(f"{'node':<22} {'DTCs':>9} {'frames/s':>9} {'TP/s':>6} {'load %':>8}")
        for node, r in j["nodes"].items():
            tp = f"{r['tp_frames_per_s']:.0f}" + ("*" if r["tp_capped"] else "")
            lines.append(f"{node:<22} {r['dtcs_active']:>4}+{r['dtcs_previously_active']:<4} {r['frames_per_s']:>9.1f} {tp:>6} {r['pct']:>8.2f}")
        lines.append(f"{'J1939 total':<22} {'':>9} {j['frames_per_s']:>9.1f} {'':>6} {j['total_pct']:>8.2f}")
        if any(r["tp_capped"] for r in j["nodes"].values()):
            lines.append("  * TP demand above one frame per BAM packet spacing: capped (the sender cannot go faster)")
        lines.append("assumptions: " + "; ".join(j["assumptions"]))
        lines.append(f"{'bus total (DBC + J1939)':<22} {nom['bus_total_pct']:>8.2f} % worst-case stuffing")
    return "\n".join(lines)
