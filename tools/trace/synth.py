"""Synthetic traces of the whole message set at its DBC cycle times.

For tests and benchmarks of the trace tools: every DBC message with a
``GenMsgCycleTime`` is sent at that period for ``duration_s``, its payload
built by the project's :class:`~ess.messages.Transmitter` (so counters roll
and CRCs are real) from values that move slowly inside each signal's DBC
range.  ``SUP_ENGINE_CMD.StepEcho`` echoes ``PLANT_CRANK.PlantStep`` and
``SUP_ESS_STATUS.EssState`` walks through a stop-start cycle, so decode,
plot and replay have something meaningful to show.  Supervisor frames follow
the plant frame of the same control period by ``reply_delay_s``.

Nothing here is a model of the machine: values are smooth test patterns.
"""

from __future__ import annotations

import heapq
import math
import zlib
from collections.abc import Iterator
from typing import Any

import can

from ess.messages import COUNTER_SIGNAL, CRC_SIGNAL, MessageCodec, MessageDef, SignalDef, Transmitter
from tools.trace.io import DATA, Frame

# the state walk of SUP_ESS_STATUS.EssState: (state, seconds in it)
ESS_CYCLE: tuple[tuple[str, float], ...] = (
    ("RUNNING", 2.0),
    ("IDLE_COUNTDOWN", 1.0),
    ("STOPPING", 0.5),
    ("STOPPED", 2.0),
    ("CRANKING", 0.5),
    ("HANDOVER", 0.3),
)


def ess_state_at(t: float) -> str:
    """The pattern's EssState name at ``t`` seconds from the trace start."""
    total = sum(d for _, d in ESS_CYCLE)
    x = t % total
    for name, d in ESS_CYCLE:
        if x < d:
            return name
        x -= d
    return ESS_CYCLE[-1][0]


def _pattern(md: MessageDef, s: SignalDef, t: float, k: int) -> Any:
    if s.choices:
        keys = sorted(s.choices)
        return keys[(k // 50) % len(keys)]
    lo, hi = s.minimum, s.maximum
    if s.length == 1:
        return (k // 37) % 2
    if not md.protected and s.length >= 2:
        hi = min(hi, (s.mask - 1) * s.scale + s.offset)  # all ones = not available
    # a slow sine over the middle 80 % of the range, one period per ~7 s
    phase = (zlib.crc32(s.name.encode()) % 100) / 100.0  # deterministic, unlike hash()
    frac = 0.5 + 0.4 * math.sin(2 * math.pi * (t / 7.0 + phase))
    v = lo + (hi - lo) * frac
    raw = round((v - s.offset) / s.scale)
    return raw * s.scale + s.offset


def values_at(md: MessageDef, t: float, k: int, step: int) -> dict[str, Any]:
    """Physical values of message ``md`` for its ``k``-th frame at time ``t``."""
    out: dict[str, Any] = {}
    for s in md.signals:
        if md.protected and s.name in (CRC_SIGNAL, COUNTER_SIGNAL):
            continue
        if s.name in ("PlantStep", "StepEcho"):
            out[s.name] = step & 0xFFFF
        elif s.name == "EssState":
            out[s.name] = ess_state_at(t)
        else:
            out[s.name] = _pattern(md, s, t, k)
    return out


def synth_messages(
    codec: MessageCodec,
    duration_s: float,
    t0: float = 1_700_000_000.0,
    reply_delay_s: float = 0.0004,
    names: tuple[str, ...] | None = None,
) -> Iterator[can.Message]:
    """Frames of every cyclic message (or of ``names``), in time order.

    Parameters
    ----------
    codec
        The project's codec.
    duration_s
        Trace length; each message sends ``floor(duration_s / period)`` frames.
    t0
        Absolute timestamp of the first frame (s, Unix time like candump).
    reply_delay_s
        Offset of SUPERVISOR frames behind the plant frames of the same period.
    names
        Restrict to these messages.
    """
    tx = Transmitter(codec)
    heap: list[tuple[float, int, str, int]] = []
    order = {n: i for i, n in enumerate(codec.by_name)}
    crank_period = codec.by_name["PLANT_CRANK"].cycle_time_s
    for name, md in codec.by_name.items():
        if md.cycle_time_s <= 0 or (names is not None and name not in names):
            continue
        off = reply_delay_s if md.sender == "SUPERVISOR" else 0.0
        heapq.heappush(heap, (off, order[name], name, 0))
    while heap:
        t_rel, o, name, k = heapq.heappop(heap)
        md = codec.by_name[name]
        t_nom = k * md.cycle_time_s
        if t_nom >= duration_s - 1e-12:
            continue
        step = round(t_nom / crank_period)
        yield tx.frame(name, values_at(md, t_nom, k, step), timestamp=t0 + t_rel)
        heapq.heappush(heap, ((k + 1) * md.cycle_time_s + (t_rel - t_nom), o, name, k + 1))


def synth_frames_fast(codec: MessageCodec, duration_s: float, t0: float = 1_700_000_000.0, reply_delay_s: float = 0.0004) -> Iterator[Frame]:
    """As :func:`synth_messages` but as :data:`~tools.trace.io.Frame` tuples, for long benchmark traces.

    Payloads are encoded by the codec for the first 16 x 64 frames of each
    message and then reused in turn (counters and CRCs stay consistent, values
    repeat every 1024 frames); generating 4 million frames one by one through
    the encoder would take longer than the benchmark itself.
    """
    tables: dict[str, list[bytes]] = {}
    tx = Transmitter(codec)
    for name, md in codec.by_name.items():
        if md.cycle_time_s <= 0:
            continue
        tables[name] = [bytes(tx.frame(name, values_at(md, k * md.cycle_time_s, k, k)).data) for k in range(1024)]
    heap: list[tuple[float, int, str, int]] = []
    order = {n: i for i, n in enumerate(codec.by_name)}
    for name, md in codec.by_name.items():
        if name in tables:
            off = reply_delay_s if md.sender == "SUPERVISOR" else 0.0
            heap.append((off, order[name], name, 0))
    heapq.heapify(heap)
    while heap:
        t_rel, o, name, k = heapq.heappop(heap)
        md = codec.by_name[name]
        t_nom = k * md.cycle_time_s
        if t_nom >= duration_s - 1e-12:
            continue
        data = tables[name][k & 1023]
        yield (t0 + t_rel, md.frame_id, True, DATA, len(data), data)
        heapq.heappush(heap, ((k + 1) * md.cycle_time_s + (t_rel - t_nom), o, name, k + 1))


def synth_j1939(
    duration_s: float,
    t0: float = 1_700_000_000.0,
    faults: dict[str, set[str]] | None = None,
    requests_per_s: float = 0.0,
    requester_sa: int = 249,
) -> list[Frame]:
    """The J1939 traffic of both nodes' stacks (:mod:`ess.j1939`) on a lockstep bus at the control
    period: address claims at ``t0``, DM1 once a second and on change (TP.BAM for more than one
    DTC), and, with ``requests_per_s``, the answers to a tool at ``requester_sa`` that requests
    Address Claimed, SOFT, CI, DM1 and DM2 from each node that often (the tool claims its address
    first, with the NAME of an off-board diagnostic tool: J1939-81 function 129 in industry group 0,
    address 249 = Off-board Diagnostic-Service Tool #1).  ``faults`` = {"supervisor":
    fault names, "plant": ...} present from the start (default: every DTC of both tables).

    The frames are the stacks' own, with their own timing; merge them with :func:`synth_messages`
    for a trace of the whole bus (``python -m tools.trace.synth``)."""
    from ess.j1939.address import address_claimed_frame, request_frame
    from ess.j1939.name import Name
    from ess.j1939.ids import PGN_ADDRESS_CLAIMED, PGN_CI, PGN_DM1, PGN_DM2, PGN_SOFT
    from ess.j1939.lockstep import STEP_S, Bus, params, stack

    p = params()
    sup, plant = stack(p, "supervisor"), stack(p, "plant")
    bus = Bus(sup, plant)
    bus.start()
    if requests_per_s > 0:
        tool = Name(True, 0, 0, 0, 129, 0, 0, 2047, 3)
        bus.put([address_claimed_frame(tool, requester_sa)], "tool")
    faults = faults if faults is not None else {"supervisor": set(p.dtc_table("supervisor")), "plant": set(p.dtc_table("plant"))}
    sup.set_faults(set(faults.get("supervisor", ())), 0.0)
    plant.set_faults(set(faults.get("plant", ())), 0.0)
    asks = (PGN_ADDRESS_CLAIMED, PGN_SOFT, PGN_CI, PGN_DM1, PGN_DM2)
    next_req = 0.5 if requests_per_s > 0 else float("inf")  # after the claims stand
    k = 0
    steps = round(duration_s / STEP_S)
    for _ in range(steps):
        bus.run(STEP_S)
        if bus.t >= next_req - 1e-12:
            # one request each step, in turn, so they spread over the second as a tool's would
            node = (sup, plant)[k % 2]
            pgn = asks[(k // 2) % len(asks)]
            bus.put([request_frame(pgn, requester_sa, node.source_address)], "tool")
            k += 1
            next_req += 1.0 / (requests_per_s * 2 * len(asks))
    return [(t0 + t, f.can_id, True, DATA, len(f.data), f.data) for t, _who, f in bus.log if t < duration_s]


def main(argv: list[str] | None = None) -> int:
    """``python -m tools.trace.synth OUT [--duration-s S] [--j1939] [--requests-per-s R]``: a synthetic trace."""
    import argparse

    from ess.messages import load_codec
    from tools.trace import io as trace_io

    ap = argparse.ArgumentParser(prog="python -m tools.trace.synth", description=main.__doc__)
    ap.add_argument("out", help="trace file (.log/.asc/.blf/.mf4)")
    ap.add_argument("--duration-s", type=float, default=10.0)
    ap.add_argument("--j1939", action="store_true", help="add both stacks' J1939 traffic, every DTC active")
    ap.add_argument("--requests-per-s", type=float, default=0.0, help="with --j1939: a tool's requests for each answered PGN, per node and second")
    a = ap.parse_args(argv)
    frames = [trace_io.message_to_frame(m) for m in synth_messages(load_codec(), a.duration_s)]
    if a.j1939:
        frames = sorted(frames + synth_j1939(a.duration_s, requests_per_s=a.requests_per_s), key=lambda f: f[0])
    trace_io.write_messages(a.out, (trace_io.frame_to_message(f) for f in frames))
    print(f"wrote {a.out}: {len(frames)} frames over {a.duration_s:g} s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
