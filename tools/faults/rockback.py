"""The run-down's rocking after an ESS stop, measured in the closed loop (the figures behind
``engine.at_rest_time_s`` and ``engine.unexpected_start_at_rest_speed_rpm`` in config/ess.toml).

``python -m tools.faults.rockback [--stops N]``: N ESS stops of the real plant (idle 800-950 rpm,
coolant 60-100 C, ambient -5-40 C, a plant noise seed each), the engine speed as the supervisor
sees it (PLANT_CRANK EngineSpeedHr) at every 2 ms step from the fuel cut to 6 s after; then, for
each candidate rest definition (at or below a speed for a time), the highest speed any engine
turned after it had been at rest so, and how late after STOPPED that rest came.  JSON with
``--json``.
"""

from __future__ import annotations

import argparse
import json
import sys
from typing import Any

from plant_sim.node import idle_operator
from plant_sim.plant import InitialConditions
from sim.build import build
from sim.loop import CoarseWhenSteady, run_closed_loop
from supervisor.codes import EssState

REST_SPEEDS_RPM = (5.0, 10.0, 20.0, 30.0)
REST_TIMES_S = (0.1, 0.2, 0.3, 0.5)


def stop_trace(seed: int) -> list[tuple[float, float, int]]:
    """(t, speed the supervisor sees, ESS state) at every step of STOPPING and STOPPED of one stop."""
    rpm = (800.0, 850.0, 950.0)[seed % 3]
    coolant = (85.0, 60.0, 100.0)[seed % 3]
    ambient = (25.0, -5.0, 40.0)[(seed // 3) % 3]
    pn, sup = build(idle_operator(ambient), initial=InitialConditions(engine_speed_rpm=rpm, coolant_temp_C=coolant, ambient_temp_C=ambient), seed=seed)
    rows: list[tuple[float, float, int]] = []

    def rec(s: Any, p: Any) -> None:
        if s.last is not None and s.last.ess.state in (EssState.STOPPING, EssState.STOPPED):
            rows.append((p.t_s, s.measurement(s.now_s).engine_speed_rpm, int(s.last.ess.state)))

    run_closed_loop(pn, sup, 11.0, steps=CoarseWhenSteady(10))  # the ESS stops it at 10 s (engine-on time)
    sup.set_step_multiple(1)
    run_closed_loop(pn, sup, 6.0, on_record=rec)
    return rows


def after_rest(rows: list[tuple[float, float, int]], rest_rpm: float, rest_s: float) -> tuple[float, float | None]:
    """(the highest |speed| after the engine had been at or below ``rest_rpm`` for ``rest_s`` in
    STOPPED, the time from STOPPED to that rest - None if it never rested so)."""
    stopped = [(t, v) for t, v, s in rows if s == int(EssState.STOPPED)]
    if not stopped:
        return 0.0, None
    since = armed = None
    worst = 0.0
    for t, v in stopped:
        if abs(v) <= rest_rpm:
            since = t if since is None else since
            if armed is None and t - since >= rest_s - 1e-9:
                armed = t
        else:
            since = None
        if armed is not None and t > armed:
            worst = max(worst, abs(v))
    return worst, None if armed is None else armed - stopped[0][0]


def measure(stops: int) -> dict[str, Any]:
    traces = [stop_trace(seed) for seed in range(stops)]
    table = []
    for rest_rpm in REST_SPEEDS_RPM:
        for rest_s in REST_TIMES_S:
            res = [after_rest(r, rest_rpm, rest_s) for r in traces]
            table.append(
                {
                    "rest_rpm": rest_rpm,
                    "rest_s": rest_s,
                    "max_speed_after_rpm": round(max(w for w, _ in res), 1),
                    "rest_after_stopped_max_s": round(max((a for _, a in res if a is not None), default=float("nan")), 3),
                    "never_rested": sum(1 for _, a in res if a is None),
                }
            )
    stopped_max = max((abs(v) for r in traces for _, v, s in r if s == int(EssState.STOPPED)), default=0.0)
    return {"stops": stops, "max_speed_in_stopped_rpm": round(stopped_max, 1), "table": table}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m tools.faults.rockback", description=__doc__.split("\n\n")[0])
    ap.add_argument("--stops", type=int, default=19)
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args(argv)
    doc = measure(a.stops)
    if a.json:
        print(json.dumps(doc, indent=1))
        return 0
    print(f"{doc['stops']} ESS stops; highest speed in STOPPED {doc['max_speed_in_stopped_rpm']:.1f} rpm (the rocking)")
    print("at rest = <= rpm for s | highest speed after it | rest reached after STOPPED (max) | never at rest")
    for row in doc["table"]:
        print(f"  <= {row['rest_rpm']:4.0f} rpm for {row['rest_s']:.1f} s | {row['max_speed_after_rpm']:6.1f} rpm | {row['rest_after_stopped_max_s']:.2f} s | {row['never_rested']}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
