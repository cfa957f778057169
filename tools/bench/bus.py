"""Plant and supervisor processes on udp_multicast: lockstep speed, real-time deadlines, latency, bus load.

* lockstep: the stop-start cycle (``--lockstep-s`` simulated seconds at the 2 ms
  control period); the real-time factor is simulated time over wall time from the
  first answered step (target >= 5x);
* real time: ``--realtime-s`` wall seconds at 500 Hz; deadline misses (periods
  without a fresh command at the step) as a fraction of the steps (target <= 0.1 %),
  the supervisor's frame-in (``PLANT_CRANK`` received) to command-out
  (``SUP_ENGINE_CMD`` sent) latency p50/p99 (target p99 <= 1 ms) and the plant's
  round trip;
* bus load of the DBC message set at 500 kbit/s with worst-case bit stuffing
  (:func:`tools.trace.busload.nominal_bus_load`; target <= 40 %).

Both processes run in a private network namespace (loopback only).  A benchmark,
not a test: the figures depend on the machine and its load, and ``host`` says
what it ran on.
"""

from __future__ import annotations

import argparse
import tempfile
from typing import Any

from ess.messages import load_codec
from tools.process_pair import UDP_ARGS, NetNamespace, NetNamespaceError, netns_unavailable_reason, run_pair
from tools.trace.busload import nominal_bus_load


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--lockstep-s", type=float, default=20.0, help="simulated seconds of the lockstep run (default 20)")
    parser.add_argument("--realtime-s", type=float, default=60.0, help="wall seconds of the real-time run (default 60)")
    parser.add_argument("--bitrate", type=int, default=500_000, help="bit rate for the bus load (default 500000)")


def run(args: argparse.Namespace) -> dict[str, Any]:
    reason = netns_unavailable_reason()
    if reason:
        raise NetNamespaceError(f"ess bench bus needs a private network namespace: {reason}")
    from ess.progress import Progress

    out: dict[str, Any] = {}
    bar = Progress(2, "ess bench bus (lockstep pair, real-time pair)", lines=True, every_s=0.0, unit="runs")
    with tempfile.TemporaryDirectory(prefix="ess-bench-bus-") as tmp, NetNamespace() as ns:
        lk = run_pair(
            ["--mode", "lockstep", "--operator", "stop-start-cycle", "--duration-s", str(args.lockstep_s), "--record-every", "500", *UDP_ARGS],
            ["--mode", "lockstep", *UDP_ARGS],
            ns=ns,
            workdir=f"{tmp}/lockstep",
            timeout_s=max(600.0, 60 * args.lockstep_s),
            log_level="WARNING",
        )
        bar.update(1)
        p, s = lk.plant, lk.supervisor
        out["lockstep"] = {
            "control_period_s": p.get("control_period_s"),
            "sim_s": p.get("sim_s"),
            "wall_s": p.get("wall_s"),
            "real_time_factor": p.get("real_time_factor"),
            "target_real_time_factor_min": 5.0,
            "command_timeouts": p.get("command_timeouts"),
            "round_trip_us": p.get("round_trip"),
            "supervisor_latency_us": s.get("latency"),
            "stops": s.get("stops"),
        }
        rt = run_pair(
            ["--mode", "realtime", "--operator", "stop-start-cycle", "--duration-s", str(args.realtime_s), "--record-every", "500", *UDP_ARGS],
            ["--mode", "realtime", *UDP_ARGS],
            ns=ns,
            workdir=f"{tmp}/realtime",
            timeout_s=args.realtime_s + 300.0,
            log_level="WARNING",
        )
        bar.update(2)
        bar.close()
        p, s = rt.plant, rt.supervisor
        steps = p.get("steps") or 0
        # the first step runs before any command can exist: not a miss of the loop
        misses = max(0, (p.get("deadline_misses") or 0) - 1)
        out["realtime"] = {
            "rate_Hz": 1.0 / p["control_period_s"] if p.get("control_period_s") else None,
            "steps": steps,
            "wall_s": p.get("wall_s"),
            "deadline_misses": misses,
            "deadline_miss_pct": 100.0 * misses / steps if steps else None,
            "target_deadline_miss_pct_max": 0.1,
            "overruns": p.get("overruns"),
            "echo_lag_steps": p.get("echo_lag_steps"),
            "supervisor_latency_us": s.get("latency"),
            "target_latency_p99_us_max": 1000.0,
            "plant_round_trip_us": p.get("round_trip"),
            "plant_step_us": p.get("step_wall"),
            "plant_step_late_us": p.get("step_late"),
            "supervisor_silent_ticks": s.get("silent_ticks"),
            "stops": s.get("stops"),
            "realtime_priority": {"plant": p.get("realtime_priority"), "supervisor": s.get("realtime_priority")},
        }
    nom = nominal_bus_load(load_codec(), args.bitrate)
    out["bus_load"] = {
        "bitrate": args.bitrate,
        "worst_case_stuffing_pct": nom["total_pct"],
        "no_stuffing_pct": nom["total_pct_no_stuffing"],
        "frames_per_s": nom["frames_per_s"],
        "target_pct_max": 40.0,
    }
    return out
