"""Record the duty cycles' series and compare them with a reference recording (a speed change must not move them).

    python -m tools.bench.identical dump OUT.npz          # with the code on sys.path (a reference checkout: PYTHONPATH=...)
    python -m tools.bench.identical compare REF.npz NEW.npz

``dump`` runs idle-heavy (1 h), dig-and-dump and cold-morning, each with the ESS on and off, and
stores every recorded series, the supervisor's decisions in words and the bench figures
(:func:`sim.report.run_metrics`), plus the receive counters of both nodes.  ``compare`` prints, per
series, whether it is bit-identical, else the largest absolute difference and where; it exits 1 when
any series differs by more than ``--atol`` (default 0: bit-identical; ``--roundoff SERIES=ATOL`` for
one series) or any decision, figure or counter differs at all.
"""

from __future__ import annotations

import argparse
import json
import sys

import numpy as np

CASES = (("idle-heavy", True), ("idle-heavy", False), ("dig-and-dump", True), ("dig-and-dump", False), ("cold-morning", True), ("cold-morning", False))


def dump(out: str, duration_s: float | None, only: str | None) -> None:
    from sim.cli import scenario_path
    from sim.report import run_metrics
    from sim.scenario import run_scenario

    arrays: dict[str, np.ndarray] = {}
    meta: dict[str, object] = {}
    for name, ess in CASES:
        if only and name != only:
            continue
        tag = f"{name}|{'on' if ess else 'off'}"
        r = run_scenario(scenario_path(name), ess_enabled=ess, duration_s=duration_s)
        for k, v in r.series.items():
            arrays[f"{tag}|{k}"] = np.asarray(v)
        m = run_metrics(r.series)
        meta[tag] = {
            "metrics": {k: (v if isinstance(v, (int, float, str, type(None))) else repr(v)) for k, v in m.items()},
            "decisions": [[t, e] for t, e in r.decisions],
            "fine_steps": r.fine_steps,
            "coarse_steps": r.coarse_steps,
            "supervisor_rejected": {str(k): v for k, v in r.supervisor.rx.rejected_by_reason().items()},
            "plant_rejected": {str(k): v for k, v in r.plant_node.rx.rejected_by_reason().items()},
        }
        print(f"{tag}: {r.series['t_s'][-1]:.1f} s simulated in {r.wall_s:.1f} s wall", file=sys.stderr)
    np.savez_compressed(out, meta=np.array(json.dumps(meta)), **arrays)


def compare(ref: str, new: str, atol: float, roundoff: dict[str, float] | None = None) -> int:
    a, b = np.load(ref), np.load(new)
    bad = 0
    ma, mb = json.loads(str(a["meta"])), json.loads(str(b["meta"]))
    for tag in sorted(set(ma) | set(mb)):
        if ma.get(tag) != mb.get(tag):
            for k in sorted(set(ma.get(tag, {})) | set(mb.get(tag, {}))):
                if ma.get(tag, {}).get(k) != mb.get(tag, {}).get(k):
                    print(f"DIFFERS {tag} {k}: {ma.get(tag, {}).get(k)!r:.300} != {mb.get(tag, {}).get(k)!r:.300}")
            bad += 1
    keys = sorted((set(a.files) | set(b.files)) - {"meta"})
    same = 0
    for k in keys:
        if k not in a.files or k not in b.files:
            print(f"MISSING {k}")
            bad += 1
            continue
        x, y = a[k], b[k]
        if x.shape != y.shape:
            print(f"SHAPE {k}: {x.shape} != {y.shape}")
            bad += 1
            continue
        if np.array_equal(x, y, equal_nan=True):
            same += 1
            continue
        d = np.abs(x - y)
        d[np.isnan(x) & np.isnan(y)] = 0.0
        i = int(np.nanargmax(d))
        rel = float(d[i] / max(abs(x[i]), 1e-300))
        tol = (roundoff or {}).get(k.rsplit("|", 1)[-1], atol)
        print(f"{'ROUNDOFF' if d[i] <= tol else 'DIFFERS'} {k}: max |diff| {d[i]:.3g} (rel {rel:.3g}) at row {i}, {int((d > 0).sum())} rows differ")
        if not d[i] <= tol:
            bad += 1
    print(f"{same} of {len(keys)} series bit-identical; {len(ma)} cases' figures, decisions and counters {'identical' if bad == 0 else 'compared'}")
    return 1 if bad else 0


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m tools.bench.identical", description=__doc__.splitlines()[0])
    sub = p.add_subparsers(dest="cmd", required=True)
    d = sub.add_parser("dump")
    d.add_argument("out")
    d.add_argument("--duration-s", type=float, default=None)
    d.add_argument("--only", default=None, help="one scenario name")
    c = sub.add_parser("compare")
    c.add_argument("ref")
    c.add_argument("new")
    c.add_argument("--atol", type=float, default=0.0, help="largest difference allowed in any series (default 0: bit-identical)")
    c.add_argument("--roundoff", action="append", default=[], metavar="SERIES=ATOL", help="a larger allowance for one series, e.g. soc_estimate=1e-12")
    args = p.parse_args(argv)
    if args.cmd == "dump":
        dump(args.out, args.duration_s, args.only)
        return 0
    try:
        roundoff = {k: float(v) for k, v in (item.split("=", 1) for item in args.roundoff)}
    except ValueError:
        p.error("--roundoff takes SERIES=ATOL, e.g. soc_estimate=1e-12")
    return compare(args.ref, args.new, args.atol, roundoff)


if __name__ == "__main__":
    sys.exit(main())
