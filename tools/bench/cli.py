"""``ess bench NAME``: benchmarks that print JSON.

Each benchmark is a module ``tools/bench/<name>.py`` with ``add_arguments(parser)``
and ``run(args) -> dict``.  Speed and memory targets are measured here, never in
timed tests: this machine is shared and noisy, so every figure says what it ran
on (``host``) and how often it repeated.
"""

from __future__ import annotations

import argparse
import importlib
import json
import os
import platform
import sys
from typing import Any

BENCHMARKS: tuple[str, ...] = ("plant", "closed-loop", "scenario", "bus", "trace", "identify", "starter-sizing", "fleet")


def _module(name: str) -> Any:
    return importlib.import_module(f"tools.bench.{name.replace('-', '_')}")


def host_info() -> dict[str, Any]:
    return {
        "python": platform.python_version(),
        "machine": platform.machine(),
        "cpus": os.cpu_count(),
        "platform": platform.platform(),
    }


def _available() -> list[str]:
    out = []
    for name in BENCHMARKS:
        try:
            _module(name)
        except ModuleNotFoundError as exc:
            if exc.name == f"tools.bench.{name.replace('-', '_')}":
                continue
            raise
        out.append(name)
    return out


def _emit(out: dict[str, Any]) -> None:
    json.dump({**out, "host": host_info()}, sys.stdout, indent=2, default=float)
    sys.stdout.write("\n")


def _run_one(args: argparse.Namespace) -> int:
    import time

    t0 = time.monotonic()
    print(f"ess bench {args.bench_name}: running (JSON on stdout at the end)", file=sys.stderr, flush=True)
    res = _module(args.bench_name).run(args)
    print(f"ess bench {args.bench_name}: done in {time.monotonic() - t0:.1f} s", file=sys.stderr, flush=True)
    _emit({"benchmark": args.bench_name, **res})
    return 0


def _run_all(args: argparse.Namespace) -> int:
    from ess.progress import Progress

    results: dict[str, Any] = {}
    names = _available()
    bar = Progress(len(names), "ess bench all", lines=True, every_s=0.0, unit="benchmarks")
    for k, name in enumerate(names):
        mod = _module(name)
        sub = argparse.ArgumentParser()
        mod.add_arguments(sub)
        results[name] = mod.run(sub.parse_args([]))  # each with its defaults
        bar.update(k + 1)
    bar.close()
    _emit({"benchmark": "all", "results": results})
    return 0


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("bench", help="benchmarks (print JSON)")
    bsub = p.add_subparsers(dest="bench_name", metavar="NAME")
    bsub.required = True
    a = bsub.add_parser("all", help="every benchmark with its defaults")
    a.set_defaults(func=_run_all)
    for name in _available():
        mod = _module(name)
        b = bsub.add_parser(name, help=(mod.__doc__ or "").strip().splitlines()[0] if mod.__doc__ else None)
        mod.add_arguments(b)
        b.set_defaults(func=_run_one, bench_name=name)
