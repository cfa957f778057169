"""The bus load the J1939 traffic adds, with the project's busload tool (tools/trace/busload.py,
``ess trace busload``): computed from the frames the stacks send, and measured on a lockstep trace
of both stacks with every DTC active, added to the DBC message set at its cycle times
(``ess trace busload --dbc-nominal``).  The issue's bound: <= 40 % at 500 kbit/s, worst-case stuffing."""

from __future__ import annotations

import pytest

from ess.j1939.ids import PGN_ADDRESS_CLAIMED, parse_id
from ess.j1939.lockstep import Bus, params, stack
from ess.j1939.tp import packets_for
from ess.messages import load_codec
from tools.trace.busload import frame_bits, measure_bus_load, nominal_bus_load
from tools.trace.io import DATA

BITRATE = 500_000
P = params()


def dm1_frames_per_s(n_dtcs: int) -> int:
    """Frames per second of one node's DM1 at 1 Hz: one frame up to one DTC, else BAM (1 + packets)."""
    return 1 if n_dtcs <= 1 else 1 + packets_for(2 + 4 * n_dtcs)


def j1939_pct(n_sup: int, n_plant: int) -> float:
    bits = (dm1_frames_per_s(n_sup) + dm1_frames_per_s(n_plant)) * frame_bits(8) / (P.timing.dm1_period_ms / 1e3)
    return 100.0 * bits / BITRATE


def test_computed_load_with_every_dtc_active_stays_within_40_percent() -> None:
    dbc = nominal_bus_load(load_codec(), BITRATE)["total_pct"]
    n_sup, n_plant = len(P.dtc_table("supervisor")), len(P.dtc_table("plant"))
    assert dm1_frames_per_s(0) == dm1_frames_per_s(1) == 1 and dm1_frames_per_s(2) == 3 and dm1_frames_per_s(n_sup) == 15
    assert j1939_pct(0, 0) == pytest.approx(0.064)  # two single-frame DM1 a second
    worst = dbc + j1939_pct(n_sup, n_plant)
    print(f"\nDBC nominal {dbc:.2f} %, + J1939 steady state: no DTC {j1939_pct(0, 0):.3f} %, all {n_sup}+{n_plant} DTCs {j1939_pct(n_sup, n_plant):.3f} % -> {worst:.2f} %")
    assert worst <= 40.0


def test_measured_on_a_lockstep_trace_of_both_stacks() -> None:
    sup, plant = stack(P, "supervisor"), stack(P, "plant")
    bus = Bus(sup, plant)
    bus.start()
    sup.set_faults(set(P.dtc_table("supervisor")), 0.0)
    plant.set_faults(set(P.dtc_table("plant")), 0.0)
    bus.run(20.0)
    trace = [(t, f.can_id, True, DATA, len(f.data), f.data) for t, _w, f in bus.log]
    claims = [x for x in trace if parse_id(x[1]).pgn == PGN_ADDRESS_CLAIMED]
    assert len(claims) == 2  # one per node at start, uncontested
    steady = [x for x in trace if x[0] >= 1.0]
    rep = measure_bus_load(steady, load_codec(), BITRATE, window_s=0.1)
    j = rep.to_json()
    dbc = nominal_bus_load(load_codec(), BITRATE)["total_pct"]
    print(f"\nmeasured J1939 (1..20 s, all DTCs active): {j['total_pct']:.3f} % mean, peak {j['peak_pct']:.2f} % in 100 ms; DBC nominal + mean = {dbc + j['total_pct']:.2f} %")
    assert j["total_pct"] == pytest.approx(j1939_pct(len(P.dtc_table("supervisor")), 1), rel=0.05)
    assert dbc + j["total_pct"] <= 40.0
    # the BAM spacing keeps J1939 bursts small: at most 2 TP frames of one sender plus a DM1 in 100 ms
    assert j["peak_pct"] <= 100.0 * 4 * frame_bits(8) / (0.1 * BITRATE)
