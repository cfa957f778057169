"""In-process closed loop (plant + supervisor over the DBC at 2 ms): real-time factor of a start."""

from __future__ import annotations

import argparse
import time
from typing import Any


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--method", default="proposed", help="start method to time (default proposed)")
    p.add_argument("--duration-s", type=float, default=4.0, help="simulated seconds per run (default 4)")
    p.add_argument("--repeats", type=int, default=3, help="runs; the best is reported (default 3)")


def run(args: argparse.Namespace) -> dict[str, Any]:
    from tools.loop_cli import run_start

    run_start(args.method, duration_s=0.2)  # warm-up: numba cache load, imports
    walls = []
    for i in range(args.repeats):
        t0 = time.perf_counter()
        run_start(args.method, duration_s=args.duration_s, seed=i)
        walls.append(time.perf_counter() - t0)
    best = min(walls)
    return {
        "method": args.method,
        "control_period_s": 0.002,
        "simulated_s": args.duration_s,
        "wall_s": walls,
        "real_time_factor": args.duration_s / best,
        "target_real_time_factor": 20.0,
        "note": "best of repeats; every frame is encoded, CRC-checked and decoded through the DBC codec",
    }
