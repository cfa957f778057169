"""Trace tools on a long trace: candump parsing (ours vs python-can's LogReader), check, decode, bus load.

Generates a trace of the whole message set at its DBC cycle times (default one
hour: 1202 frames/s, about 4.3 million frames), writes it as a candump -L log,
and times each pass over it.  ``can.LogReader`` is timed on the first
``--logreader-frames`` frames and extrapolated (it is the slow path this
module replaces for .log files).
"""

from __future__ import annotations

import argparse
import io
import itertools
import os
import tempfile
import time
from pathlib import Path
from typing import Any

import can

from ess.messages import load_codec
from tools.trace import io as trace_io
from tools.trace.busload import measure_bus_load, nominal_bus_load
from tools.trace.check import TraceChecker
from tools.trace.decode import FrameFormatter, write_lines
from tools.trace.synth import synth_frames_fast


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--duration-s", type=float, default=3600.0, help="trace length (default 3600 s)")
    parser.add_argument("--logreader-frames", type=int, default=200_000, help="frames to time python-can's LogReader on")
    parser.add_argument("--keep", metavar="FILE", help="keep the generated .log here")


def run(args: argparse.Namespace) -> dict[str, Any]:
    from ess.progress import Progress

    codec = load_codec()
    # a line after each timed stage (outside the timers): generate, parse, LogReader, check, decode, one signal, busload
    bar = Progress(7, "ess bench trace", lines=True, every_s=0.0, unit="stages")
    with tempfile.TemporaryDirectory() as td:
        path = Path(args.keep) if args.keep else Path(td) / "bench.log"
        t = time.perf_counter()
        n = trace_io.write_candump(path, synth_frames_fast(codec, args.duration_s))
        gen_s = time.perf_counter() - t
        bar.update(1)
        size = os.path.getsize(path)

        t = time.perf_counter()
        k = sum(1 for _ in trace_io.iter_trace(path))
        parse_s = time.perf_counter() - t
        bar.update(2)
        assert k == n

        m = min(n, args.logreader_frames)
        t = time.perf_counter()
        reader = can.LogReader(str(path))
        for _ in itertools.islice(reader, m):
            pass
        reader.stop()
        lr_s = time.perf_counter() - t
        bar.update(3)

        t = time.perf_counter()
        rep = TraceChecker(codec).feed_all(trace_io.iter_trace(path))
        check_s = time.perf_counter() - t
        bar.update(4)

        t = time.perf_counter()
        with open(os.devnull, "w") as out:
            lines = write_lines(trace_io.iter_trace(path), FrameFormatter(codec), out)
        decode_s = time.perf_counter() - t
        bar.update(5)

        t = time.perf_counter()
        sel = FrameFormatter(codec, {"SUP_ESS_STATUS": ["EssState"]})
        sel_lines = write_lines(trace_io.iter_trace(path), sel, io.StringIO())
        decode_sel_s = time.perf_counter() - t
        bar.update(6)

        t = time.perf_counter()
        bl = measure_bus_load(trace_io.iter_trace(path), codec, 500_000)
        busload_s = time.perf_counter() - t
        bar.update(7)
        bar.close()

    us = 1e6 / n
    return {
        "trace_duration_s": args.duration_s,
        "frames": n,
        "file_MB": size / 1e6,
        "generate_s": gen_s,
        "parse_candump_s": parse_s,
        "parse_candump_us_per_frame": parse_s * us,
        "python_can_logreader_us_per_frame": lr_s * 1e6 / m,
        "python_can_logreader_extrapolated_s": lr_s * n / m,
        "check_s": check_s,
        "check_us_per_frame": check_s * us,
        "check_faults": rep.total,
        "decode_all_lines_s": decode_s,
        "decode_all_lines_us_per_frame": decode_s * us,
        "decode_lines": lines,
        "decode_one_signal_s": decode_sel_s,
        "decode_one_signal_lines": sel_lines,
        "busload_s": busload_s,
        "busload_total_pct": bl.to_json()["total_pct"],
        "nominal_busload_pct_500k": nominal_bus_load(codec, 500_000)["total_pct"],
        "target": "decode and check of a 1-hour trace < 60 s each",
        "check_under_60_s": check_s < 60.0,
        "decode_under_60_s": decode_s < 60.0,
    }
