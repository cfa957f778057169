"""``ess monitor``: the thin loop around :mod:`tools.monitor.state` - frames from a bus or a trace.

On a bus (``--interface``/``--channel``, as every bus command): each received frame goes through
the receive path; the screen's time runs on from the last frame's timestamp by the wall time
since it arrived, so ages grow when a sender falls silent.  On a trace (``--trace FILE``): the
frames are played at ``--speed`` times their recorded pace (0 = as fast as they can be read).
On a terminal the screen is redrawn ``--refresh-hz`` times a second (Rich) and ``q`` quits;
otherwise (or with ``--plain``) the snapshot is printed as text every ``--print-every-s`` and at
the end.
"""

from __future__ import annotations

import argparse
import contextlib
import logging
import os
import select
import sys
import time
from collections.abc import Iterator
from typing import Any

import can

from ess.errors import UserError
from tools.monitor.state import MonitorState
from tools.monitor.view import plain, render

log = logging.getLogger(__name__)


@contextlib.contextmanager
def _keys() -> Iterator[Any]:
    """Single key presses from a terminal's stdin (cbreak mode), or nothing when it is not one."""
    if not sys.stdin.isatty():
        yield lambda: None
        return
    import termios
    import tty

    fd = sys.stdin.fileno()
    old = termios.tcgetattr(fd)
    tty.setcbreak(fd)

    def read() -> str | None:
        r, _, _ = select.select([fd], [], [], 0)
        return os.read(fd, 1).decode(errors="replace") if r else None

    try:
        yield read
    finally:
        termios.tcsetattr(fd, termios.TCSADRAIN, old)


def _frames_from_trace(path: str, speed: float) -> Iterator[tuple[can.Message | None, float]]:
    """(frame, trace time now) at ``speed`` x the recorded pace; (None, now) while waiting."""
    from tools.trace.io import read_messages

    t0_trace = t0_wall = None
    for msg in read_messages(path):
        ts = float(msg.timestamp)
        if t0_trace is None:
            t0_trace, t0_wall = ts, time.monotonic()
        if speed > 0:
            while True:
                due = t0_wall + (ts - t0_trace) / speed
                wait = due - time.monotonic()
                if wait <= 0:
                    break
                yield None, t0_trace + (time.monotonic() - t0_wall) * speed
                time.sleep(min(wait, 0.02))
        yield msg, ts


def _cmd_monitor(args: argparse.Namespace) -> int:
    from ess.messages import load_codec
    from ess.receive import load_bus_config

    if args.speed < 0:
        raise UserError(f"--speed = {args.speed}: must be >= 0 (0 = as fast as possible)")
    if args.refresh_hz <= 0 or args.refresh_hz > 50:
        raise UserError(f"--refresh-hz = {args.refresh_hz}: must be in (0, 50]")
    codec = load_codec(args.dbc) if args.dbc else load_codec()
    bc = load_bus_config()
    state = MonitorState(codec, max_counter_delta=bc.monitor.max_counter_delta, stale_after_periods=bc.monitor.stale_after_periods)
    tty = sys.stdout.isatty() and not args.plain
    bus = None
    if args.trace:
        if not os.path.exists(args.trace):
            raise UserError(f"{args.trace}: trace file not found")
        source = f"trace {args.trace} at {'full speed' if args.speed == 0 else f'{args.speed:g}x'}"
        frames: Iterator[tuple[can.Message | None, float]] = _frames_from_trace(args.trace, args.speed)
    else:
        from ess.bus import open_bus, settings_from_args

        settings = settings_from_args(args)
        bus = open_bus(settings)
        source = f"bus {settings.describe()}"
        frames = _bus_frames(bus)
    status = ""
    t_start = time.monotonic()
    period = 1.0 / args.refresh_hz
    next_draw = 0.0
    next_print = time.monotonic() + args.print_every_s if args.print_every_s > 0 else float("inf")
    now_s = 0.0
    ended = False
    live = None
    try:
        with _keys() as key, contextlib.ExitStack() as stack:
            if tty:
                from rich.console import Console
                from rich.live import Live

                console = Console()
                live = stack.enter_context(Live(render(state.snapshot(0.0), source), console=console, screen=True, auto_refresh=False))
            while True:
                k = key()
                if k in ("q", "Q"):
                    break
                if not ended:
                    try:
                        msg, now_s = next(frames)
                    except StopIteration:
                        ended, status = True, "END OF TRACE"
                        msg = None
                    if msg is not None:
                        state.feed(msg)
                else:
                    time.sleep(0.05)
                wall = time.monotonic()
                if args.duration_s is not None and wall - t_start >= args.duration_s:
                    break
                if ended and not tty:
                    break
                if wall >= next_draw and live is not None:
                    next_draw = wall + period
                    with contextlib.suppress(OSError):  # follow the terminal's size (a resized window)
                        console.size = os.get_terminal_size(sys.stdout.fileno())
                    live.update(render(state.snapshot(now_s), source, status), refresh=True)
                if wall >= next_print and not tty:
                    next_print = wall + args.print_every_s
                    print(plain(state.snapshot(now_s), source, status) + "\n", flush=True)
    finally:
        if bus is not None:
            bus.shutdown()
    if not tty:
        print(plain(state.snapshot(now_s), source, status or "end"), flush=True)
    return 0


def _bus_frames(bus: can.BusABC) -> Iterator[tuple[can.Message | None, float]]:
    """(frame, now) from a live bus; now = the last frame's timestamp plus the wall time since."""
    t_frame = None
    wall_at = time.monotonic()
    while True:
        try:
            msg = bus.recv(timeout=0.02)
        except can.CanError as exc:
            log.warning("receive failed: %s", exc)
            msg = None
        w = time.monotonic()
        if msg is not None:
            t_frame, wall_at = float(msg.timestamp), w
            yield msg, t_frame
        else:
            yield None, (t_frame + (w - wall_at)) if t_frame is not None else 0.0


def register(sub: argparse._SubParsersAction) -> None:
    from ess.bus import add_bus_arguments

    p = sub.add_parser(
        "monitor",
        help="live decoded view of the bus or of a trace: ESS state, inhibits, restart reason, battery, starter, message rates and rejections",
        description=__doc__.split("\n\n")[0] if __doc__ else None,
    )
    add_bus_arguments(p)
    p.add_argument("--trace", metavar="FILE", help="play a trace (candump -L .log, .asc, .blf, ...) instead of listening to a bus")
    p.add_argument("--speed", type=float, default=1.0, help="trace playback speed: 1 = as recorded (default), 10 = ten times faster, 0 = as fast as possible")
    p.add_argument("--refresh-hz", type=float, default=4.0, help="screen redraws per second (default 4)")
    p.add_argument("--duration-s", type=float, help="stop after this much wall time (default: until q, Ctrl-C or the end of the trace)")
    p.add_argument("--plain", action="store_true", help="plain text instead of the terminal screen")
    p.add_argument("--print-every-s", type=float, default=0.0, help="plain text: also print the snapshot every this many seconds (default only at the end)")
    p.add_argument("--dbc", help="DBC file (default dbc/ess.dbc)")
    p.set_defaults(func=_cmd_monitor)
