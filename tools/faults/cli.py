"""``ess faults``: run the attack and fault campaign of issue 15 and print the table (or JSON).

Every case runs in process (a third sender on the in-process bus, :mod:`tools.faults.inprocess`);
the forged-command, forged-operator and crank-flood cases also run across processes (plant, supervisor and a forger on
``udp_multicast`` in a private network namespace, :mod:`tools.faults.procs`) unless
``--in-process-only``.  Columns: the case, where it ran, whether it was detected (by which node,
after how many attack frames and ms), whether the safe state was reached, and what the engine did.
Exit status 0 whatever the outcome (a campaign reports; the tests judge), 2 for an unknown case.
"""

from __future__ import annotations

import argparse
import logging
import tempfile
import time
from pathlib import Path
from typing import Any

from ess.errors import UserError
from ess.jsonout import finite_json
from tools.faults.inprocess import IN_PROCESS_CASES, CaseResult

PROCESS_CASES = ("forged_cmd", "forged_operator_one", "forged_operator_stream", "random_crank_flood")


def _detected(r: CaseResult) -> str:
    if not r.detected:
        return "no"
    parts = []
    for node, d in r.detection.items():
        if not isinstance(d, dict):
            continue
        frames = d.get("frames")
        if frames is None:
            continue
        ms = d.get("ms")
        parts.append(f"{node} {frames} fr" + (f"/{ms:g} ms" if isinstance(ms, (int, float)) else ""))
    return "yes" + (f" ({', '.join(parts)})" if parts else "")


def table(results: list[CaseResult]) -> str:
    rows = [("case", "where", "detected (attack frames / ms)", "safe", "engine")]
    for r in results:
        rows.append((r.case, r.where, _detected(r), "yes" if r.safe_state else "NO", r.engine))
    widths = [max(len(row[i]) for row in rows) for i in range(5)]
    out = []
    for n, row in enumerate(rows):
        out.append(" | ".join(c.ljust(w) for c, w in zip(row, widths)).rstrip())
        if n == 0:
            out.append("-+-".join("-" * w for w in widths))
    notes = [f"  {r.case}: {r.note}" for r in results if r.note]
    return "\n".join(out + (["", "notes:", *notes] if notes else []))


def run(cases: list[str], *, processes: bool, workdir: str | None) -> list[CaseResult]:
    unknown = [c for c in cases if c not in IN_PROCESS_CASES]
    if unknown:
        raise UserError(f"unknown case(s) {', '.join(unknown)} (one of {', '.join(IN_PROCESS_CASES)})")
    results = [IN_PROCESS_CASES[c]() for c in cases]
    if processes:
        from tools.faults.procs import run_conflict_case, run_flood_case, run_operator_case
        from tools.process_pair import netns_unavailable_reason

        why = netns_unavailable_reason()
        for c in (c for c in cases if c in PROCESS_CASES):
            if why is not None:
                results.append(CaseResult(IN_PROCESS_CASES[c].__doc__ or c, "processes", False, {}, False, "not run", "not run", note=f"no private network namespace: {why}"))
                continue
            with tempfile.TemporaryDirectory(prefix="ess-faults-") as tmp:
                wd = Path(workdir or tmp) / c
                if c == "random_crank_flood":
                    results.append(run_flood_case(wd))
                elif c.startswith("forged_operator"):
                    results.append(run_operator_case(wd, stream=c.endswith("stream")))
                else:
                    results.append(run_conflict_case(wd))
    return results


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--case", action="append", default=[], metavar="NAME", help=f"run only this case (repeatable): {', '.join(IN_PROCESS_CASES)}")
    parser.add_argument("--in-process-only", action="store_true", help="skip the cases across processes (udp_multicast in a private network namespace)")
    parser.add_argument("--json", action="store_true", help="print the results as JSON instead of the table")
    parser.add_argument("--workdir", help="keep the processes' logs and summaries here (default: a temporary directory)")
    parser.add_argument("--secoc", action="store_true", help="print what AUTOSAR SecOC would cost this message set in bus load (from the DBC) and exit")
    parser.add_argument("--verbose", action="store_true", help="show the nodes' warnings (conflicts, untrusted streams, rejected steps)")


def _main(args: argparse.Namespace) -> int:
    if not args.verbose:
        logging.getLogger().setLevel(logging.ERROR)
    if args.secoc:
        from ess.messages import load_codec
        from tools.faults.secoc import secoc_table

        print(secoc_table(load_codec()))
        return 0
    t0 = time.perf_counter()
    results = run(args.case or list(IN_PROCESS_CASES), processes=not args.in_process_only, workdir=args.workdir)
    if args.json:
        doc: dict[str, Any] = {"wall_s": round(time.perf_counter() - t0, 1), "cases": [r.as_dict() for r in results]}
        print(finite_json(doc))
    else:
        print(table(results))
    return 0


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("faults", help="attack and fault campaign (issue 15): forged frames, floods, step jumps; table or --json")
    add_arguments(p)
    p.set_defaults(func=_main)
