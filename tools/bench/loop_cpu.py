"""CPU seconds of the scenario loop alone (no start-up), for profiles and A/B runs of the per-step path.

    python -m tools.bench.loop_cpu [DURATION_S] [SCENARIO]     # default 900 s of idle-heavy, ESS on

A 5 s run first (the compiled plant loaded from its cache), then the timed run: prints the loop's
CPU seconds (``time.process_time``), its wall seconds and the simulated figures, which a speed
change must leave as they are.  Under ``py-spy record -r 250 -f raw -o P.txt -- python -m
tools.bench.loop_cpu 900`` it gives the profiles of docs/PERFORMANCE.md section 3.1.
"""

from __future__ import annotations

import sys
import time


def main(argv: list[str] | None = None) -> int:
    from sim.cli import scenario_path
    from sim.report import run_metrics
    from sim.scenario import run_scenario

    args = sys.argv[1:] if argv is None else argv
    duration = float(args[0]) if args else 900.0
    name = args[1] if len(args) > 1 else "idle-heavy"
    run_scenario(scenario_path(name), duration_s=5.0)
    c0 = time.process_time()
    r = run_scenario(scenario_path(name), duration_s=duration)
    cpu = time.process_time() - c0
    m = run_metrics(r.series)
    print(
        f"cpu {cpu:.2f} wall {r.wall_s:.2f} rtf {r.series['t_s'][-1] / r.wall_s:.1f} "
        f"stops {m['stops']} fuel {m['fuel_L']!r} vmin {m['battery_voltage_min_V']!r}"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
