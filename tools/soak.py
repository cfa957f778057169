"""``ess soak``: the plant and the supervisor as two processes in lockstep for N simulated hours.

Both processes run on python-can ``udp_multicast`` inside a private network
namespace that this command creates (only a loopback device exists there, so
no frame leaves the machine; needs root or unprivileged user namespaces), or on
any bus given with ``--interface/--channel`` (e.g. socketcan ``vcan0``), with
the ``duty-cycle`` operator of :mod:`plant_sim.process`.  The report compares
with the same scenario run in-process (:func:`sim.loop.run_closed_loop`,
same seed, operator and initial conditions):

* RSS of both processes over time, and the growth after warm-up;
* frame-fault counters (rejections by reason, deadline misses, time-outs);
* ESS stop and restart counts, and the engine-speed trace difference.

The two processes and their namespace are :mod:`tools.process_pair`.
"""

from __future__ import annotations

import argparse
import json
import re
import tempfile
import threading
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from ess.errors import UserError
from ess.progress import Progress
from tools.process_pair import UDP_ARGS, NetNamespace, NetNamespaceError, netns_unavailable_reason, run_pair


_PLANT_TIME = re.compile(rb"t=(\d+(?:\.\d+)?) s step")


class _PlantLogProgress:
    """Progress of the process pair from the plant's log (its ``t=... s step ...`` lines, the
    simulated time of each operator event), read by a thread once a second."""

    def __init__(self, log_path: Path, bar: Progress) -> None:
        self.path, self.bar = log_path, bar
        self._stop = threading.Event()
        self._t = threading.Thread(target=self._run, daemon=True)

    def __enter__(self) -> _PlantLogProgress:
        self._t.start()
        return self

    def _run(self) -> None:
        pos, latest = 0, 0.0
        while not self._stop.wait(1.0):
            try:
                with open(self.path, "rb") as fh:
                    fh.seek(pos)
                    chunk = fh.read()
                    pos += len(chunk)
            except OSError:
                continue
            for m in _PLANT_TIME.finditer(chunk):
                latest = max(latest, float(m.group(1)))
            self.bar.update(latest)

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._t.join(timeout=5)
        self.bar.close()


def in_process_reference(
    operator: str, duration_s: float, *, seed: int = 0, record_every: int = 1, progress: Progress | None = None
) -> dict[str, Any]:
    """The same operator, seed and initial conditions on the in-process closed loop
    (``progress`` is updated with the simulated time at every recorded row)."""
    from plant_sim.process import build_plant_node
    from supervisor.codes import EssState
    from supervisor.node import SupervisorNode
    from sim.loop import run_closed_loop

    sup = SupervisorNode.from_config()
    pn = build_plant_node(operator, seed=seed, lockstep=True, control_period_s=sup.dt)
    t0 = time.perf_counter()
    res = run_closed_loop(pn, sup, duration_s, record_every=record_every, on_record=(lambda _s, p: progress.update(p.t_s)) if progress else None)
    if progress is not None:
        progress.close()
    wall = time.perf_counter() - t0
    s = res.series
    states = [int(x) for x in s["ess_state"]]
    return {
        "wall_s": wall,
        "t_s": s["t_s"].tolist(),
        "engine_speed_rpm": s["engine_speed_rpm"].tolist(),
        "ess_state": states,
        "stops": sup.ess.stops,
        "restarts": count_restarts(states, int(EssState.STOPPED), int(EssState.RUNNING)),
        "deadline_misses": pn.deadline_misses,
        "supervisor_rejected": sup.rx.rejected_by_reason(),
        "plant_rejected": pn.rx.rejected_by_reason(),
    }

def count_restarts(states: Sequence[int], stopped: int, running: int) -> int:
    """Number of STOPPED -> ... -> RUNNING sequences in a state trace."""
    n = 0
    was_stopped = False
    for s in states:
        if s == stopped:
            was_stopped = True
        elif s == running and was_stopped:
            n += 1
            was_stopped = False
    return n

def rss_growth(samples: Sequence[tuple[float, int]], warmup_frac: float) -> dict[str, Any]:
    """RSS after warm-up: first sample after ``warmup_frac`` of the run vs the largest later one."""
    pts = [(t, r) for t, r in samples if r > 0]
    if len(pts) < 2:
        return {"samples": len(pts), "growth_pct": None}
    t_end = pts[-1][0]
    after = [r for t, r in pts if t >= warmup_frac * t_end]
    if not after:
        return {"samples": len(pts), "growth_pct": None}
    base = after[0]
    return {
        "samples": len(pts),
        "warmup_end_kB": base,
        "max_after_warmup_kB": max(after),
        "end_kB": pts[-1][1],
        "growth_pct": 100.0 * (max(after) - base) / base,
    }

def soak(
    hours: float,
    *,
    bus_args: Sequence[str] | None = None,
    workdir: str | Path | None = None,
    seed: int = 0,
    rss_every_s: float = 60.0,
    warmup_frac: float = 0.1,
    reference: bool = True,
    progress: bool = True,
) -> dict[str, Any]:
    """Run the duty-cycle soak; see the module docstring.  ``progress``: a bar on a terminal's
    stderr, a plain line every 10 s otherwise (the simulated time reached)."""
    duration_s = hours * 3600.0
    record_every = 500  # 1 s of simulated time at 2 ms
    wd = Path(workdir) if workdir else Path(tempfile.mkdtemp(prefix="ess-soak-"))
    plant_args = [
        "--mode", "lockstep", "--operator", "duty-cycle", "--duration-s", str(duration_s), "--seed", str(seed),
        "--record-every", str(record_every), "--rss-every-s", str(rss_every_s),
    ]  # fmt: skip
    sup_args = ["--mode", "lockstep"]
    timeout = max(600.0, duration_s * 2.0)  # the lockstep run is faster than real time

    def bar(label: str) -> Progress:
        return Progress(duration_s, f"ess soak: {label}", enabled=None if progress else False, lines=progress, every_s=10.0, unit="s simulated")

    wd.mkdir(parents=True, exist_ok=True)
    with _PlantLogProgress(wd / "plant.log", bar("processes")):
        res = _run_processes(plant_args, sup_args, bus_args, wd, timeout, rss_every_s)
    out = _report(res, wd, hours, warmup_frac)
    if reference:
        ref = in_process_reference("duty-cycle", duration_s, seed=seed, record_every=record_every, progress=bar("in-process reference"))
        _compare(out, res.plant, ref)
    return out


def _run_processes(plant_args: list[str], sup_args: list[str], bus_args: Sequence[str] | None, wd: Path, timeout: float, rss_every_s: float) -> Any:
    if bus_args:
        return run_pair([*plant_args, *bus_args], [*sup_args, *bus_args], workdir=wd, timeout_s=timeout, rss_every_s=rss_every_s / 5)
    reason = netns_unavailable_reason()
    if reason:
        raise NetNamespaceError(f"ess soak on udp_multicast needs a private network namespace: {reason}")
    with NetNamespace() as ns:
        return run_pair([*plant_args, *UDP_ARGS], [*sup_args, *UDP_ARGS], ns=ns, workdir=wd, timeout_s=timeout, rss_every_s=rss_every_s / 5)


def _report(res: Any, wd: Path, hours: float, warmup_frac: float) -> dict[str, Any]:
    from supervisor.codes import EssState

    p, s = res.plant, res.supervisor
    if res.plant_rc != 0 or not p:
        raise UserError(f"plant process failed (exit {res.plant_rc}); log in {wd / 'plant.log'}")
    states = [int(x) for x in p["series"]["ess_state"]]
    stopped, running = int(EssState.STOPPED), int(EssState.RUNNING)
    out: dict[str, Any] = {
        "hours": hours,
        "workdir": str(wd),
        "wall_s": res.wall_s,
        "real_time_factor": p.get("real_time_factor"),
        "processes": {
            "stops": s.get("stops"),
            "restarts": count_restarts(states, stopped, running),
            "plant_deadline_misses": p["deadline_misses"],
            "plant_command_timeouts": p["command_timeouts"],
            "plant_stale_echoes": p["stale_echoes"],
            "plant_rx_rejected": p["rx_rejected"],
            "supervisor_rx_rejected": s.get("rx_rejected"),
            "supervisor_silent_ticks": s.get("silent_ticks"),
            "supervisor_starter_while_stale": s.get("starter_commanded_while_stale"),
            "plant_rss": rss_growth([tuple(x) for x in p["rss_kB"]], warmup_frac),
            "supervisor_rss": rss_growth(res.supervisor_rss_kB, warmup_frac),
            "plant_rss_kB": p["rss_kB"],
            "supervisor_rss_kB": res.supervisor_rss_kB,
        },
    }
    return out


def _compare(out: dict[str, Any], p: dict[str, Any], ref: dict[str, Any]) -> None:
    """The in-process reference's figures and the engine-speed difference, into ``out``."""
    import numpy as np

    a = np.asarray(p["series"]["engine_speed_rpm"])
    b = np.asarray(ref["engine_speed_rpm"])
    n = min(a.size, b.size)
    out["in_process"] = {
        "wall_s": ref["wall_s"],
        "stops": ref["stops"],
        "restarts": ref["restarts"],
        "deadline_misses": ref["deadline_misses"],
        "supervisor_rejected": ref["supervisor_rejected"],
        "plant_rejected": ref["plant_rejected"],
    }
    out["engine_speed_max_abs_diff_rpm"] = float(np.max(np.abs(a[:n] - b[:n]))) if n else None
    out["engine_speed_identical"] = bool(n == a.size == b.size and np.array_equal(a, b))


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--hours", type=float, required=True, help="simulated hours to run")
    parser.add_argument("--seed", type=int, default=0, help="plant seed (default 0)")
    parser.add_argument("--rss-every-s", type=float, default=60.0, help="plant RSS sample period in simulated seconds (default 60)")
    parser.add_argument("--warmup-frac", type=float, default=0.1, help="fraction of the run counted as warm-up (default 0.1)")
    parser.add_argument("--no-reference", action="store_true", help="skip the in-process comparison run")
    parser.add_argument("--workdir", help="keep the processes' logs and summaries here (default a temporary directory)")
    parser.add_argument("--out", help="also write the report as JSON to this file")
    parser.add_argument("-i", "--interface", help="run on this python-can interface instead of udp_multicast in a namespace")
    parser.add_argument("-c", "--channel", help="channel for --interface")
    parser.add_argument("--no-progress", action="store_true", help="no progress on stderr (default: a bar on a terminal, a line every 10 s otherwise)")

def _main(args: argparse.Namespace) -> int:
    if args.hours <= 0:
        raise UserError("--hours must be positive")
    bus_args = None
    if args.interface:
        bus_args = ["--interface", args.interface] + (["--channel", args.channel] if args.channel else [])
    rep = soak(
        args.hours,
        bus_args=bus_args,
        workdir=args.workdir,
        seed=args.seed,
        rss_every_s=args.rss_every_s,
        warmup_frac=args.warmup_frac,
        reference=not args.no_reference,
        progress=not args.no_progress,
    )
    text = json.dumps(rep, indent=2)
    if args.out:
        Path(args.out).write_text(text + "\n")
    print(text)
    return 0

def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("soak", help="plant and supervisor processes in lockstep for N simulated hours: RSS, fault counters, stops vs in-process")
    add_arguments(p)
    p.set_defaults(func=_main)
