"""``ess trace record|convert|decode|check|plot|busload|replay|export``: bus traces with the project's DBC.

Every trace these commands write is a standard file (candump ``-L`` ``.log``,
Vector ``.asc``/``.blf``, ASAM MDF4 ``.mf4`` bus logging, by python-can's writers), and
every command reads those formats whoever wrote them.  Commands that read a trace take
several files, or a rotated set (``OUT.log`` for ``OUT_000.log``, ``OUT_001.log``, ...),
and read them in order as one trace.  Exit codes (:mod:`ess.errors`): 0 fine, 2 bad
option or DBC, 3 bus cannot be opened, 4 trace missing, corrupt, with a non-finite
or backward-stepping timestamp (line number named), or - for ``check``, a CI gate
that must not pass on nothing - empty or without a frame of the message set;
5 a stated threshold crossed (``check --max-faults``, ``replay --max-diffs``).
The other commands read an empty trace with a notice on stderr.  JSON output
never holds NaN.  Long runs draw a progress bar on stderr when it is a terminal.
"""

from __future__ import annotations

import argparse
import logging
import sys
import time
from pathlib import Path
from typing import Any

from ess.jsonout import finite_json
from ess.bus import LinkHealth, add_bus_arguments, open_bus, settings_from_args
from ess.errors import CheckFailed, TraceError, UserError
from ess.messages import load_codec
from ess.proc import raise_receive_buffer
from tools.progress import Progress
from tools.trace import io as trace_io
from tools.trace.busload import format_busload, format_nominal, measure_bus_load, nominal_bus_load, nominal_j1939_load
from tools.trace.check import KINDS, CheckLimits, TraceChecker, format_report
from tools.trace.decode import FrameFormatter, resolve_filters, write_lines, write_table

log = logging.getLogger(__name__)


def _codec(args: argparse.Namespace):  # noqa: ANN202 - MessageCodec
    return load_codec(args.dbc) if getattr(args, "dbc", None) else load_codec()


def _frames(paths: str | list[str], progress: bool = True):  # noqa: ANN202 - Iterator[Frame]
    return trace_io.iter_traces([paths] if isinstance(paths, str) else paths, progress=progress)


def _name(paths: str | list[str]) -> str:
    """The trace(s) as messages name them."""
    if isinstance(paths, str):
        return paths
    return paths[0] if len(paths) == 1 else f"{paths[0]} (+{len(paths) - 1} more)"


class _Counted:
    """Frames passed through, counted: for the notice on an empty trace."""

    def __init__(self, frames) -> None:  # noqa: ANN001
        self._it = iter(frames)
        self.n = 0

    def __iter__(self):  # noqa: ANN204
        for fr in self._it:
            self.n += 1
            yield fr


def _notice_if_empty(path: str, n: int, command: str) -> None:
    if n == 0:
        print(f"ess trace {command}: notice: {path} holds no frame", file=sys.stderr)


# --------------------------------------------------------------------------- record


def _record(args: argparse.Namespace) -> int:
    if args.rotate_mb is not None and args.rotate_mb <= 0:
        raise UserError("--rotate-mb must be > 0")
    if args.rotate_s is not None and args.rotate_s <= 0:
        raise UserError("--rotate-s must be > 0")
    out = Path(args.out)
    trace_io.trace_format(out)
    rot_bytes = int(args.rotate_mb * 1024 * 1024) if args.rotate_mb else None
    settings = None
    if not args.from_file:
        settings = settings_from_args(args)
        _warn_if_private(settings)
    sim = _use_sim_time(args) if not args.from_file else False
    rot = trace_io.RotatingTraceWriter(out, rot_bytes, args.rotate_s, channel=args.log_channel)
    writer: Any = rot
    if sim:
        from supervisor.node import load_node_params
        from tools.trace.simtime import SimTimeStamper

        writer = SimTimeStamper(rot, _codec(args), load_node_params().control_period_s)
    n = 0
    t_start = time.monotonic()
    prog = Progress(args.max_frames or 0, f"recording {out.name}")
    try:
        if args.from_file:
            for msg in (trace_io.frame_to_message(fr) for fr in _frames(args.from_file, progress=False)):
                writer.on_message_received(msg)
                n += 1
                if args.max_frames and n >= args.max_frames:
                    break
                if not n & 0xFFF:
                    prog.update(n, n)
        else:
            assert settings is not None
            bus = open_bus(settings)
            # a recorder that falls behind a faster-than-real-time lockstep pair must not lose frames
            # to a full socket buffer (udp_multicast, socketcan): the kernel holds the backlog
            raise_receive_buffer(bus, args.receive_buffer_bytes)
            # the one counted receive of the bus processes: a udp_multicast datagram that is not a
            # frame from this host, or a socket error, is counted and logged, never raised
            link = LinkHealth("ess trace record")
            try:
                while True:
                    el = time.monotonic() - t_start
                    if args.duration_s is not None and el >= args.duration_s:
                        break
                    timeout = 0.2 if args.duration_s is None else max(0.0, min(0.2, args.duration_s - el))
                    msg = link.recv(bus, timeout)
                    if msg is None:
                        continue
                    writer.on_message_received(msg)
                    n += 1
                    if args.max_frames and n >= args.max_frames:
                        break
                    if not n & 0xFF:
                        prog.update(n, n)
            except KeyboardInterrupt:
                pass  # Ctrl-C ends a recording; the files are closed below
            finally:
                bus.shutdown()
            if link.dropped or link.outages:
                print(f"ess trace record: not recorded: {link.summary()}", file=sys.stderr)
    finally:
        writer.stop()
        prog.close(n)
    how = " (simulated time from PLANT_CRANK.PlantStep, 2026-01-01T00:00:00Z + t)" if sim and not writer.wall else ""
    print(f"recorded {n} frames in {time.monotonic() - t_start:.1f} s to {', '.join(str(p) for p in rot.files)}{how}")
    if args.from_file:
        _notice_if_empty(_name(args.from_file), n, "record")
    return 0


#: Interfaces whose frames never leave this process: a recorder on them hears only itself.
_PRIVATE_INTERFACES = {"virtual": "in-process only (python-can's virtual bus): no other process's frames reach it"}


def _warn_if_private(settings: Any) -> None:  # noqa: ANN401 - ess.bus.BusSettings
    why = _PRIVATE_INTERFACES.get(settings.interface)
    if why:
        print(
            f"ess trace record: warning: interface {settings.interface!r} is {why}; "
            "record another process's traffic with -i udp_multicast -c 239.74.163.2 or -i socketcan -c vcan0",
            file=sys.stderr,
        )


def _use_sim_time(args: argparse.Namespace) -> bool:
    if args.time == "auto":
        import tomllib

        from ess import paths

        try:
            with open(paths.config_file("process"), "rb") as fh:
                return tomllib.load(fh).get("plant", {}).get("mode", "lockstep") == "lockstep"
        except (OSError, ValueError):
            return False
    return bool(args.time == "sim")


# --------------------------------------------------------------------------- convert


def _convert(args: argparse.Namespace) -> int:
    out = Path(args.out)
    trace_io.trace_format(out)
    if any(Path(p).resolve() == out.resolve() for p in trace_io.expand_traces(args.trace)):
        raise UserError(f"{out}: the output would overwrite an input")
    n = 0
    w = trace_io.open_writer(out, channel=args.log_channel)
    try:
        for fr in _frames(args.trace, progress=not args.no_progress):
            w.on_message_received(trace_io.frame_to_message(fr))
            n += 1
    finally:
        w.stop()
    print(f"converted {n} frames to {out}")
    _notice_if_empty(_name(args.trace), n, "convert")
    return 0


# --------------------------------------------------------------------------- export


def _export(args: argparse.Namespace) -> int:
    from tools.trace.export import export_mf4

    codec = _codec(args)
    out = Path(args.mf4)
    if out.suffix.lower() != ".mf4":
        raise UserError(f"--mf4 {out}: the file name must end in .mf4")
    sel = resolve_filters(codec, args.message, args.signal) or None
    counts = export_mf4(_frames(args.trace, progress=not args.no_progress), codec, out, sel)
    total = sum(counts.values())
    print(f"wrote {out}: {total} decoded frames, " + ", ".join(f"{k} {v}" for k, v in counts.items() if v))
    _notice_if_empty(_name(args.trace), total, "export")
    return 0


# --------------------------------------------------------------------------- decode


def _decode(args: argparse.Namespace) -> int:
    codec = _codec(args)
    sel = resolve_filters(codec, args.message, args.signal)
    counted = _Counted(_frames(args.trace, progress=not args.no_progress and args.output is not None))
    frames = iter(counted)
    rel = None
    if args.relative:
        first = next(frames, None)
        if first is None:
            _notice_if_empty(_name(args.trace), 0, "decode")
            return 0
        rel = first[0]
        frames = _chain(first, frames)
    out = open(args.output, "w", encoding="utf-8") if args.output else sys.stdout  # noqa: SIM115
    try:
        if args.table or args.csv:
            if not sel:
                raise UserError("--table/--csv needs --message or --signal (one column per signal)")
            write_table(frames, codec, sel, out, csv=args.csv, relative_to=rel, limit=args.limit)
        else:
            write_lines(frames, FrameFormatter(codec, sel or None, rel), out, limit=args.limit)
    finally:  # a closed stdout (| head) ends quietly in ess.cli
        if out is not sys.stdout:
            out.close()
    _notice_if_empty(_name(args.trace), counted.n, "decode")
    return 0


def _chain(first, rest):  # noqa: ANN001, ANN202
    yield first
    yield from rest


# --------------------------------------------------------------------------- check


def _parse_max(items: list[str] | None) -> dict[str, int]:
    out: dict[str, int] = {}
    for it in items or ():
        k, sep, v = it.partition("=")
        if not sep or k not in KINDS:
            raise UserError(f"--max expects KIND=N with KIND one of {', '.join(KINDS)}; got {it!r}")
        try:
            out[k] = int(v)
        except ValueError:
            raise UserError(f"--max {it!r}: N must be an integer") from None
    return out


def _check(args: argparse.Namespace) -> int:
    codec = _codec(args)
    per_kind = _parse_max(args.max)
    try:
        limits = CheckLimits(args.lost_after_periods, args.stale_after_periods, args.early_below_periods, args.bam_spacing_tolerance_ms / 1e3)
    except ValueError as exc:
        raise UserError(str(exc)) from None
    rep = TraceChecker(codec, limits).feed_all(_frames(args.trace, progress=not args.no_progress))
    if rep.frames == 0:
        raise TraceError(f"{_name(args.trace)}: empty trace (no frame): nothing to check")
    if not any(st.frames for st in rep.messages.values()) and not rep.j1939.get("frames"):
        raise TraceError(f"{_name(args.trace)}: no frame of the DBC's message set and no J1939 frame among {rep.frames} frame(s): nothing to check")
    if args.json:
        print(finite_json(rep.to_json(args.list)))
    else:
        print(format_report(rep, args.list))
    crossed = []
    if args.max_faults is not None and args.max_faults >= 0 and rep.total > args.max_faults:
        crossed.append(f"{rep.total} faults > --max-faults {args.max_faults}")
    counts = rep.counts()
    for k, lim in per_kind.items():
        if counts[k] > lim:
            crossed.append(f"{counts[k]} {k} > --max {k}={lim}")
    if crossed:
        raise CheckFailed(f"{_name(args.trace)}: " + "; ".join(crossed))
    return 0


# --------------------------------------------------------------------------- plot


def _plot(args: argparse.Namespace) -> int:
    from tools.trace.plot import plot_trace

    codec = _codec(args)
    sel = resolve_filters(codec, None, args.signal)
    sigs = [(m, s) for m, ss in sel.items() for s in (ss or ())]
    counted = _Counted(_frames(args.trace))
    res = plot_trace(counted, codec, sigs, args.out, title=args.title or Path(args.trace[0]).name)
    _notice_if_empty(_name(args.trace), counted.n, "plot")
    empty = [k for k, n in res["samples"].items() if n == 0]  # type: ignore[union-attr]
    print(f"wrote {args.out}: " + ", ".join(f"{k} ({n} samples)" for k, n in res["samples"].items()))  # type: ignore[union-attr]
    if empty:
        raise TraceError(f"{_name(args.trace)}: no valid frames for {', '.join(empty)}")
    return 0


# --------------------------------------------------------------------------- busload


def _busload(args: argparse.Namespace) -> int:
    codec = _codec(args)
    opt, bitrate = ("--bitrate-bps", args.bitrate_bps) if args.bitrate_bps is not None else ("--bitrate", args.bitrate)
    if not 10_000 <= bitrate <= 1_000_000:
        raise UserError(f"{opt} {bitrate} outside 10000..1000000")
    if args.dbc_nominal:
        nom = nominal_bus_load(codec, bitrate)
        if args.j1939_requests_per_s < 0:
            raise UserError(f"--j1939-requests-per-s {args.j1939_requests_per_s} must be >= 0")
        if not args.no_j1939:
            from ess.j1939.params import load_j1939

            nom["j1939"] = nominal_j1939_load(load_j1939(), bitrate, args.j1939_requests_per_s)
            nom["bus_total_pct"] = nom["total_pct"] + nom["j1939"]["total_pct"]
        print(finite_json(nom) if args.json else format_nominal(nom))
        return 0
    if not args.trace:
        raise UserError("give a TRACE or --dbc-nominal")
    if args.window_ms <= 0:
        raise UserError("--window-ms must be > 0")
    rep = measure_bus_load(_frames(args.trace, progress=not args.no_progress), codec, bitrate, args.window_ms / 1e3)
    print(finite_json(rep.to_json()) if args.json else format_busload(rep))
    _notice_if_empty(_name(args.trace), rep.frames, "busload")
    return 0


# --------------------------------------------------------------------------- replay


def _replay(args: argparse.Namespace) -> int:
    from tools.trace.replay import default_node_factory, format_replay, replay

    codec = _codec(args)
    try:
        factory = default_node_factory(
            controllers=tuple(args.controllers), ess=tuple(args.ess_config), node=tuple(args.node_config), mode=args.mode, codec=codec
        )
    except ModuleNotFoundError as exc:
        if exc.name and "supervisor" in exc.name:
            raise UserError("replay needs supervisor/node.py (SupervisorNode), which this checkout does not have") from None
        raise
    tol: dict[str, float] = {}
    for it in args.tolerance or ():
        k, sep, v = it.partition("=")
        try:
            tol[k] = float(v)
        except ValueError:
            sep = ""
        if not sep:
            raise UserError(f"--tolerance expects SIGNAL=VALUE or MSG.SIGNAL=VALUE, got {it!r}")
    rep = replay(_frames(args.trace, progress=not args.no_progress), codec, factory(), tol)
    if args.json:
        print(finite_json(rep.to_json(args.list), default=str))
    else:
        print(format_replay(rep, args.list))
    if rep.compared["SUP_ENGINE_CMD"] == 0:
        raise TraceError(f"{_name(args.trace)}: no recorded SUP_ENGINE_CMD to compare with")
    if rep.total > args.max_diffs:
        raise CheckFailed(f"{_name(args.trace)}: {rep.total} differing frames > --max-diffs {args.max_diffs}")
    return 0


# --------------------------------------------------------------------------- parser


_TRACE_HELP = "trace file(s): .log (candump -L), .asc, .blf, .mf4; several are read in order, OUT.log stands for a rotated set OUT_000.log ..."


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("trace", help="record, convert, decode, check, plot, bus load, replay and MDF4 export of CAN traces (.log/.asc/.blf/.mf4)")
    tsub = p.add_subparsers(dest="trace_command", metavar="ACTION")
    tsub.required = True

    def common(q: argparse.ArgumentParser, trace: bool = True) -> None:
        if trace:
            q.add_argument("trace", metavar="TRACE", nargs="+", help=_TRACE_HELP)
        q.add_argument("--dbc", help="DBC file (default: the project's dbc/ess.dbc)")
        q.add_argument("--no-progress", action="store_true", help="no progress bar even on a terminal")

    r = tsub.add_parser("record", help="log a live bus to .log (candump -L), .asc, .blf or .mf4")
    r.add_argument("out", metavar="OUT", help="output file; the extension picks the format")
    r.add_argument("--rotate-mb", type=float, help="start a new file OUT_NNN.ext every N MiB")
    r.add_argument("--rotate-s", type=float, help="start a new file every S seconds of frame time")
    r.add_argument("--duration-s", type=float, help="stop after T seconds (default: until Ctrl-C)")
    r.add_argument("--max-frames", type=int, help="stop after N frames")
    r.add_argument("--from-file", metavar="TRACE", nargs="+", help="read frames from trace(s) instead of a bus (conversion, tests)")
    r.add_argument(
        "--time",
        choices=("auto", "sim", "wall"),
        default="auto",
        help="frame stamps: sim = simulated time of a lockstep run, rebuilt from PLANT_CRANK.PlantStep "
        "(2026-01-01T00:00:00Z + step x control period); wall = receive time; auto (default) = sim when "
        "config/process.toml's [plant] mode is lockstep (wall if no PLANT_CRANK comes)",
    )
    r.add_argument("--log-channel", default="vcan0", help="channel name written in .log lines for frames without one")
    r.add_argument(
        "--receive-buffer-bytes",
        type=int,
        default=16 * 1024 * 1024,
        help="socket receive buffer asked for (default 16 MiB, ~20000 queued frames: a lockstep pair runs faster than the recorder)",
    )
    add_bus_arguments(r)
    r.set_defaults(func=_record)

    cv = tsub.add_parser("convert", help="convert trace(s) to another format (.log/.asc/.blf/.mf4), frames and stamps unchanged")
    cv.add_argument("trace", metavar="TRACE", nargs="+", help=_TRACE_HELP)
    cv.add_argument("out", metavar="OUT", help="output file; the extension picks the format")
    cv.add_argument("--log-channel", default="vcan0", help="channel name written in .log lines (default vcan0)")
    cv.add_argument("--no-progress", action="store_true", help="no progress bar even on a terminal")
    cv.set_defaults(func=_convert)

    ex = tsub.add_parser("export", help="DBC-decoded physical signals with units (and the ESS state) to ASAM MDF4")
    common(ex)
    ex.add_argument("--mf4", required=True, metavar="OUT", help="MDF4 file to write (.mf4): one channel group per message, MSG.Signal channels")
    ex.add_argument("-m", "--message", action="append", help="only this message (name or 0x id); repeatable")
    ex.add_argument("-s", "--signal", action="append", help="only this signal (Sig or MSG.Sig); repeatable")
    ex.set_defaults(func=_export)

    d = tsub.add_parser("decode", help="print frames decoded with the DBC (by PGN and sender) and J1939: claims, requests, ACK/NACK, TP sessions, DM1/DM2 with DTC names")
    common(d)
    d.add_argument("-m", "--message", action="append", help="only this message (name or 0x id); repeatable")
    d.add_argument("-s", "--signal", action="append", help="only this signal (Sig or MSG.Sig); repeatable")
    d.add_argument("--table", action="store_true", help="a signal table (one column per selected signal) instead of one line per frame")
    d.add_argument("--csv", action="store_true", help="the signal table as CSV")
    d.add_argument("--relative", action="store_true", help="time from the first frame instead of absolute")
    d.add_argument("--limit", type=int, help="stop after N output lines")
    d.add_argument("-o", "--output", help="write to a file instead of stdout")
    d.set_defaults(func=_decode)

    c = tsub.add_parser("check", help="counter/CRC/DLC faults, lost frames, stale periods, unknown ids, range, J1939 TP and address-claim faults; CI exit code")
    common(c)
    c.add_argument("--max-faults", type=int, default=0, help="exit 5 when more faults than this (default 0); -1 never")
    c.add_argument("--max", action="append", metavar="KIND=N", help=f"exit 5 when more than N faults of KIND ({', '.join(KINDS)})")
    c.add_argument("--lost-after-periods", type=float, default=1.5, help="a gap longer than this many periods lost frames (default 1.5)")
    c.add_argument("--stale-after-periods", type=float, default=3.0, help="a gap longer than this many periods is stale (default 3)")
    c.add_argument("--early-below-periods", type=float, default=0.5, help="a frame sooner than this many periods is early (default 0.5; 0 off)")
    c.add_argument("--bam-spacing-tolerance-ms", type=float, default=1.0, help="accepted deviation from J1939-21's 50..200 ms BAM packet spacing (default 1 ms: a recorder's receive-time jitter)")
    c.add_argument("--json", action="store_true", help="JSON report")
    c.add_argument("--list", type=int, default=50, help="list at most N faults (default 50)")
    c.set_defaults(func=_check)

    pl = tsub.add_parser("plot", help="signals against time to PNG, ESS state shaded")
    common(pl)
    pl.add_argument("-s", "--signal", action="append", required=True, help="signal to plot (Sig or MSG.Sig); repeatable")
    pl.add_argument("-o", "--out", required=True, help="PNG file")
    pl.add_argument("--title", help="figure title (default: the trace name)")
    pl.set_defaults(func=_plot)

    b = tsub.add_parser("busload", help="per-message and total bus load, worst-case stuffing, peak in a sliding window")
    common(b, trace=False)
    b.add_argument("trace", metavar="TRACE", nargs="*", help=_TRACE_HELP + " (or --dbc-nominal)")
    b.add_argument("-b", "--bitrate", type=int, default=500_000, help="bit rate in bit/s (default 500000, J1939-14)")
    b.add_argument("--bitrate-bps", type=int, help=argparse.SUPPRESS)  # the old name, kept as an alias
    b.add_argument("--window-ms", type=float, default=100.0, help="sliding window of the peak (default 100 ms)")
    b.add_argument("--dbc-nominal", action="store_true", help="load of the DBC message set at its cycle times, plus the J1939 traffic of config/j1939.toml (worst case: every DTC active)")
    b.add_argument("--j1939-requests-per-s", type=float, default=1.0, help="with --dbc-nominal: requests a second to each node for each answered PGN (default 1)")
    b.add_argument("--no-j1939", action="store_true", help="with --dbc-nominal: the DBC message set only")
    b.add_argument("--json", action="store_true", help="JSON output")
    b.set_defaults(func=_busload)

    rp = tsub.add_parser("replay", help="feed a trace's plant frames to the supervisor and compare its commands")
    common(rp)
    rp.add_argument("--tolerance", action="append", metavar="SIG=VAL", help="accepted |difference| of a signal (Sig or MSG.Sig)")
    rp.add_argument("--max-diffs", type=int, default=0, help="exit 5 when more differing frames than this (default 0)")
    rp.add_argument("--json", action="store_true", help="JSON report")
    rp.add_argument("--list", type=int, default=30, help="list at most N differences (default 30)")
    rp.add_argument("--mode", choices=("lockstep", "realtime"), default="lockstep", help="how the recording ran: lockstep (default; in-process runs too) = the supervisor's time is the plant's step count, as the loop and `ess supervisor --mode lockstep` take it; realtime = frame stamps")
    rp.add_argument("--controllers", action="append", default=[], metavar="FILE", help="controller parameters of the recorded supervisor (default config/controllers.toml)")
    rp.add_argument("--ess-config", action="append", default=[], metavar="FILE", help="ESS parameters of the recorded supervisor (default config/ess.toml)")
    rp.add_argument("--node-config", action="append", default=[], metavar="FILE", help="node parameters of the recorded supervisor (default config/node.toml)")
    rp.set_defaults(func=_replay)
