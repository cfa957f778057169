"""Progress of long command-line runs on stderr: a bar on a terminal, plain lines otherwise.

On a terminal the bar is redrawn in place at most 10 times a second.  When the stream is not a
terminal (a log file, CI, a pipe) and ``lines`` is set, one plain line is written every
``every_s`` seconds of wall time and one at the end, so a long run in a log still says how far
it is; without ``lines`` nothing is written there (the trace tools' default).  The amounts are
the caller's (bytes, frames, simulated seconds); ``unit`` names them.  Wall time is read here
only to pace the drawing and to say how long the run has taken - never by the work itself.
"""

from __future__ import annotations

import sys
import time
from typing import IO

__all__ = ["Progress"]


def _amount(v: float) -> str:
    return f"{v:,.0f}" if abs(v) >= 100 or float(v).is_integer() else f"{v:,.1f}"


class Progress:
    """Progress of one run.

    Parameters
    ----------
    total
        Amount of work (bytes of input, frames, simulated seconds, ...); 0 when unknown.
    label
        Text in front of the bar.
    stream
        Where to draw; ``sys.stderr`` by default.
    enabled
        Force the bar on or off; by default on exactly when ``stream`` is a TTY.
    lines
        When the bar is off: write plain progress lines (every ``every_s`` s and at the end).
    unit
        Name of the amount in the plain lines and after the bar (e.g. ``"s simulated"``).
    """

    def __init__(
        self,
        total: float,
        label: str,
        stream: IO[str] | None = None,
        enabled: bool | None = None,
        *,
        lines: bool = False,
        every_s: float = 5.0,
        unit: str = "",
    ) -> None:
        self.stream = stream if stream is not None else sys.stderr
        self.total = max(0.0, float(total))
        self.label = label
        if enabled is None:
            isatty = getattr(self.stream, "isatty", None)
            enabled = bool(isatty and isatty())
        self.enabled = enabled
        self.lines = bool(lines) and not enabled
        self.every_s = every_s
        self.unit = unit
        self._t0 = time.monotonic()
        self._last_draw = 0.0
        self._last_line = self._t0
        self.done = 0.0
        self._lined: float | None = None  # the amount of the last plain line
        self._closed = False

    def update(self, done: float, frames: int | None = None) -> None:
        """Report ``done`` units of work so far (a bar redraws at most 10 times a second)."""
        self.done = done
        if not (self.enabled or self.lines):
            return
        now = time.monotonic()
        if self.enabled:
            if now - self._last_draw >= 0.1:
                self._last_draw = now
                self._draw(frames)
        elif now - self._last_line >= self.every_s:
            self._last_line = now
            self._line(frames)

    def _fraction(self) -> float | None:
        return min(1.0, self.done / self.total) if self.total else None

    def _tail(self, frames: int | None) -> str:
        parts = []
        if self.unit:
            parts.append(f"{_amount(self.done)}" + (f"/{_amount(self.total)}" if self.total else "") + f" {self.unit}")
        if frames is not None:
            parts.append(f"{frames:,} frames")
        parts.append(f"{time.monotonic() - self._t0:.1f} s")
        return ", ".join(parts)

    def _draw(self, frames: int | None) -> None:
        frac = self._fraction()
        if frac is not None:
            n = int(30 * frac)
            bar = "#" * n + "-" * (30 - n)
            if self.unit:
                self.stream.write(f"\r{self.label} [{bar}] {100 * frac:5.1f}% {self._tail(frames)}\x1b[K")
            else:  # the trace tools' bar, as it was
                extra = f" {frames:,} frames" if frames is not None else ""
                self.stream.write(f"\r{self.label} [{bar}] {100 * frac:5.1f}%{extra} {time.monotonic() - self._t0:5.1f} s")
        else:
            self.stream.write(f"\r{self.label} {self._tail(frames)}\x1b[K")
        self.stream.flush()

    def _line(self, frames: int | None) -> None:
        self._lined = self.done
        frac = self._fraction()
        pct = f" {100 * frac:.0f}%" if frac is not None else ""
        self.stream.write(f"{self.label}:{pct} {self._tail(frames)}\n")
        self.stream.flush()

    def close(self, frames: int | None = None) -> None:
        """The final state: the full bar and a newline, or the last plain line (once)."""
        if self._closed:
            return
        self._closed = True
        if self.enabled:
            self.done = self.total or self.done
            self._draw(frames)
            self.stream.write("\n")
            self.stream.flush()
        elif self.lines:
            self.done = self.total or self.done
            if self._lined != self.done:  # not the line just written again
                self._line(frames)

    def __enter__(self) -> Progress:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
