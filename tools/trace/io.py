"""Reading and writing bus traces: candump ``-L`` logs, Vector ``.asc`` and ``.blf``, ASAM MDF4 ``.mf4``.

The format is chosen from the file extension, as python-can does:

* ``.log`` - can-utils ``candump -L`` lines, e.g.
  ``(1700000000.123456) vcan0 18FF2127#0102030405060708`` (python-can's
  :class:`can.io.CanutilsLogWriter` appends `` R``/`` T``; both are read).
  python-can's :class:`can.io.CanutilsLogReader` builds a :class:`can.Message`
  per line, the slow part of reading a long trace (``ess bench trace`` times
  both), so :func:`iter_candump` parses the lines itself into plain tuples;
* ``.asc`` / ``.blf`` - python-can's readers and writers (slower, but these
  formats are not on the hot path of a 1-hour trace here);
* ``.mf4`` - ASAM MDF 4.10 bus logging (``CAN_DataFrame`` groups), python-can's
  MF4 reader and writer on asammdf; the file's start time is the first frame's
  whole second, so a frame's absolute time survives the round trip.

Several files, or a rotated set (``OUT_000.log``, ``OUT_001.log``, ... as
``ess trace record --rotate-*`` writes it), are read in order as one trace by
:func:`iter_traces` (:func:`expand_traces` names the parts).

Every reader yields :data:`Frame` tuples, the one representation the trace
tools share::

    (timestamp_s, arbitration_id, is_extended, kind, dlc, data)

``kind`` is :data:`DATA`, :data:`REMOTE` or :data:`ERROR`; ``data`` is
``bytes`` (empty for remote and error frames).  A tuple, not a class: it is
built two million times for a 1-hour trace.
"""

from __future__ import annotations

import binascii
import gc
import glob
import logging
import os
import re
import sys
from collections.abc import Iterable, Iterator
from pathlib import Path
from typing import Any

import can

from ess.errors import TraceError
from tools.progress import Progress

log = logging.getLogger(__name__)

DATA = 0
REMOTE = 1
ERROR = 2

Frame = tuple[float, int, bool, int, int, bytes]

CAN_ERR_FLAG = 0x20000000
CAN_ERR_BUSERROR = 0x00000080

SUFFIXES = (".log", ".asc", ".blf", ".mf4")

#: How far a timestamp may go back from the latest one before the trace is rejected as corrupt
#: (a concatenated or clock-stepped file).  Engineering judgement: frames received on different
#: CPUs or interfaces can be logged a few ms out of order (``ess trace check`` counts those as
#: ``time_backwards`` faults); 1 s is 500 control periods, beyond any such reordering.
BACKSTEP_TOLERANCE_S = 1.0
_INF = float("inf")
_FIRST_FLOOR = -1.7976931348623157e308  # before the first frame: any finite timestamp


def _bad_time(path: object, where: str, ts: float, latest: float, tol: float) -> TraceError:
    if not -_INF < ts < _INF:
        return TraceError(f"{path}:{where}: timestamp {ts!r} is not a finite number (seconds expected)")
    return TraceError(
        f"{path}:{where}: timestamp {ts:.6f} is {latest - ts:.3f} s before the latest one ({latest:.6f}); "
        f"at most {tol:g} s back is accepted (a concatenated or corrupt trace?)"
    )


def trace_format(path: str | Path) -> str:
    """The trace format of ``path`` from its extension: ``log``, ``asc``, ``blf`` or ``mf4``."""
    suffix = Path(path).suffix.lower()
    if suffix not in SUFFIXES:
        raise TraceError(f"{path}: unknown trace format {suffix or '(no extension)'!r}; use one of {', '.join(SUFFIXES)}")
    return suffix[1:]


# --------------------------------------------------------------------------- candump


def parse_candump_line(line: str | bytes) -> tuple[Frame, str] | None:
    """Parse one ``candump -L`` line into ``(frame, channel)``; None for a blank line.

    Raises
    ------
    ValueError
        The line is not in ``candump -L`` format.
    """
    if isinstance(line, str):
        line = line.encode("ascii")
    parts = line.split()
    if not parts:
        return None
    frame = _parse_parts(parts)
    return frame, parts[1].decode("ascii", "replace")


def _parse_parts(parts: list[bytes]) -> Frame:
    n = len(parts)
    if n != 3 and not (n == 4 and parts[3] in (b"R", b"T", b"r", b"t")):
        raise ValueError("expected '(timestamp) interface id#data'")
    ts_b = parts[0]
    if ts_b[:1] != b"(" or ts_b[-1:] != b")":
        raise ValueError("timestamp not in parentheses")
    ts = float(ts_b[1:-1])
    fr = parts[2]
    i = fr.find(b"#")
    if i <= 0:
        raise ValueError("no '#' between identifier and data")
    id_b = fr[:i]
    if len(id_b) not in (3, 8):
        raise ValueError("identifier must have 3 (11-bit) or 8 (29-bit) hex digits")
    can_id = int(id_b, 16)
    rest = fr[i + 1 :]
    if rest[:1] == b"#":  # CAN FD: id##<flags><data>
        rest = rest[2:]
    if rest[:1] in (b"R", b"r"):
        dlc = int(rest[1:]) if len(rest) > 1 else 0
        return (ts, can_id & 0x1FFFFFFF, len(id_b) == 8, REMOTE, dlc, b"")
    data = binascii.unhexlify(rest)
    if len(id_b) == 8 and can_id & CAN_ERR_FLAG:
        return (ts, can_id & 0x1FFFFFFF, True, ERROR, len(data), data)
    return (ts, can_id, len(id_b) == 8, DATA, len(data), data)


def iter_candump(path: str | Path, progress: Progress | None = None, tol: float = BACKSTEP_TOLERANCE_S) -> Iterator[Frame]:
    """Frames of a ``candump -L`` log, fast (no :class:`can.Message` per line).

    Raises
    ------
    TraceError
        The file is missing, a line is not in ``candump -L`` format, or its timestamp is not
        finite or more than ``tol`` seconds before the latest (the message names the line number).
    """
    try:
        fh = open(path, "rb")  # noqa: SIM115 - closed in finally
    except OSError as exc:
        raise TraceError(f"cannot read trace {path}: {exc.strerror or exc}") from None
    lineno = 0
    floor = _FIRST_FLOOR  # the latest timestamp minus the tolerance (finite: -inf fails it)
    latest = -_INF
    try:
        unhex = binascii.unhexlify
        for lineno, line in enumerate(fh, 1):
            # the common case inline: a classic data frame, optional R/T suffix
            parts = line.split()
            try:
                np_ = len(parts)
                if np_ == 3 or (np_ == 4 and parts[3] in (b"R", b"T")):
                    fr = parts[2]
                    i = fr.find(b"#")
                    ts_b = parts[0]
                    # 35 '#', 82 'R', 114 'r', 40 '(', 41 ')'
                    if (i == 8 or i == 3) and ts_b[0] == 40 and ts_b[-1] == 41 and (len(fr) == i + 1 or fr[i + 1] not in (35, 82, 114)):
                        can_id = int(fr[:i], 16)
                        if not (i == 8 and can_id & CAN_ERR_FLAG):
                            data = unhex(fr[i + 1 :])
                            ts = float(ts_b[1:-1])
                            if not floor <= ts < _INF:  # NaN, +-inf, or too far back
                                raise _bad_time(path, str(lineno), ts, latest, tol)
                            if ts > latest:
                                latest = ts
                                floor = ts - tol
                            yield (ts, can_id, i == 8, DATA, len(data), data)
                            if progress is not None and not lineno & 0xFFFF:
                                progress.update(fh.tell(), lineno)
                            continue
                if not parts:
                    continue
                frame = _parse_parts(parts)
                ts = frame[0]
                if not floor <= ts < _INF:
                    raise _bad_time(path, str(lineno), ts, latest, tol)
                if ts > latest:
                    latest = ts
                    floor = ts - tol
                yield frame
            except (ValueError, binascii.Error) as exc:
                snippet = line[:80].decode("ascii", "replace").rstrip()
                raise TraceError(f"{path}:{lineno}: not a candump -L line ({exc}): {snippet!r}") from None
    finally:
        fh.close()
    if progress is not None:
        progress.close(lineno)


def format_candump(frame: Frame, channel: str = "vcan0") -> str:
    """One ``candump -L`` line (without the newline), as can-utils writes it."""
    ts, fid, ext, kind, dlc, data = frame
    if kind == ERROR:
        ident = f"{CAN_ERR_FLAG | fid:08X}"
    else:
        ident = f"{fid:08X}" if ext else f"{fid:03X}"
    if kind == REMOTE:
        payload = "R" if not dlc else f"R{dlc}"
    else:
        payload = data.hex().upper()
    return f"({ts:.6f}) {channel} {ident}#{payload}"


def write_candump(path: str | Path, frames: Iterable[Frame], channel: str = "vcan0") -> int:
    """Write frames as a ``candump -L`` log (can-utils' exact format); returns the count.

    The bulk writer for benchmarks and large generated traces; the record
    command uses python-can's writers.
    """
    n = 0
    with open(path, "w", encoding="ascii", newline="\n") as fh:
        buf: list[str] = []
        for fr in frames:
            buf.append(format_candump(fr, channel))
            n += 1
            if len(buf) >= 8192:
                fh.write("\n".join(buf))
                fh.write("\n")
                buf.clear()
        if buf:
            fh.write("\n".join(buf))
            fh.write("\n")
    return n


# --------------------------------------------------------------------------- python-can


def message_to_frame(msg: can.Message) -> Frame:
    """A :class:`can.Message` as a :data:`Frame` tuple."""
    if msg.is_error_frame:
        return (float(msg.timestamp or 0.0), msg.arbitration_id, True, ERROR, 0, b"")
    if msg.is_remote_frame:
        return (float(msg.timestamp or 0.0), msg.arbitration_id, bool(msg.is_extended_id), REMOTE, msg.dlc, b"")
    data = bytes(msg.data)
    return (float(msg.timestamp or 0.0), msg.arbitration_id, bool(msg.is_extended_id), DATA, msg.dlc, data)


def frame_to_message(frame: Frame, channel: Any = None) -> can.Message:
    """A :data:`Frame` tuple as a :class:`can.Message`."""
    ts, fid, ext, kind, dlc, data = frame
    if kind == ERROR:
        return can.Message(timestamp=ts, is_error_frame=True, channel=channel)
    return can.Message(
        timestamp=ts,
        arbitration_id=fid,
        is_extended_id=ext,
        is_remote_frame=kind == REMOTE,
        dlc=dlc,
        data=None if kind == REMOTE else data,
        channel=channel,
        check=False,
    )


def _open_reader(path: Path) -> can.io.MessageReader:
    if path.suffix.lower() != ".mf4":
        return can.LogReader(str(path))
    # asammdf leaves a half-built object behind when a file is not MDF: its __del__ then prints
    # a traceback ("Exception ignored in ...") to stderr.  The error raised here says it in one line.
    old = sys.unraisablehook
    sys.unraisablehook = lambda _u: None
    why = None
    try:
        return can.io.MF4Reader(str(path))
    except OSError:
        raise
    except Exception as exc:  # noqa: BLE001 - asammdf's assorted errors on a corrupt file
        why = str(exc) or type(exc).__name__
    finally:
        if why is not None:  # the exception (and with it the half-built object) is gone here
            gc.collect()
        sys.unraisablehook = old
    raise TraceError(f"cannot read trace {path}: not a readable MDF4 file ({why})")


def _iter_python_can(path: Path, progress: Progress | None, tol: float = BACKSTEP_TOLERANCE_S) -> Iterator[Frame]:
    n = 0
    latest = -_INF
    floor = _FIRST_FLOOR
    try:
        reader = _open_reader(path)
    except OSError as exc:
        raise TraceError(f"cannot read trace {path}: {exc.strerror or exc}") from None
    except TraceError:
        raise
    except Exception as exc:  # python-can raises assorted errors on a corrupt header
        raise TraceError(f"cannot read trace {path}: {exc}") from None
    try:
        it = iter(reader)
        while True:
            try:
                msg = next(it)
            except StopIteration:
                break
            except Exception as exc:  # corrupt body: struct.error, ValueError, zlib.error, ...
                raise TraceError(f"{path}: corrupt {path.suffix} trace after {n} frames: {exc}") from None
            n += 1
            frame = message_to_frame(msg)
            ts = frame[0]
            if not floor <= ts < _INF:
                raise _bad_time(path, f"frame {n}", ts, latest, tol)
            if ts > latest:
                latest = ts
                floor = ts - tol
            yield frame
            if progress is not None and not n & 0x3FFF:
                progress.update(n, n)
    finally:
        reader.stop()
    if progress is not None:
        progress.close(n)


def iter_trace(path: str | Path, progress: bool | Progress = False) -> Iterator[Frame]:
    """Frames of a trace file of any supported format, in file order.

    Parameters
    ----------
    path
        ``.log`` (candump ``-L``), ``.asc``, ``.blf`` or ``.mf4``.
    progress
        True to show a progress bar on a terminal (see :class:`Progress`).

    Raises
    ------
    TraceError
        Missing, unreadable or corrupt file, an unknown extension, a directory, or a
        timestamp that is not finite or more than :data:`BACKSTEP_TOLERANCE_S` before the latest.
    """
    p = Path(path)
    fmt = _check_file(p)
    if progress is True:
        total = os.path.getsize(p) if fmt == "log" else 0
        progress = Progress(total, f"reading {p.name}")
    prog = progress if isinstance(progress, Progress) else None
    if fmt == "log":
        return iter_candump(p, prog)
    return _iter_python_can(p, prog)


_PART = re.compile(r"^(?P<stem>.*)_(?P<n>\d{3,})$")


def _part_key(p: Path) -> tuple[str, str, int] | None:
    m = _PART.match(p.stem)
    return None if m is None else (str(p.parent / m["stem"]), p.suffix.lower(), int(m["n"]))


def rotated_parts(path: str | Path) -> list[Path]:
    """The parts ``STEM_000.ext``, ``STEM_001.ext``, ... of the rotated set ``STEM.ext``, in number order
    (empty when there is none)."""
    p = Path(path)
    parts = []
    if p.parent.is_dir():
        for q in p.parent.glob(f"{glob.escape(p.stem)}_*{glob.escape(p.suffix)}"):
            k = _part_key(q)
            if k is not None and k[0] == str(p.parent / p.stem) and q.suffix == p.suffix:
                parts.append((k[2], q))
    return [q for _, q in sorted(parts)]


def expand_traces(paths: Iterable[str | Path]) -> list[Path]:
    """The trace files named by ``paths``, in reading order.

    A name that does not exist but is the base name of a rotated set (``OUT.log`` for
    ``OUT_000.log``, ``OUT_001.log``, ...) stands for the whole set.  When every name given is a
    part of one rotated set (a shell glob ``OUT_*.log``), the parts are read in number order
    (the glob's order puts ``OUT_1000`` before ``OUT_101``).  Each file is checked (exists, a
    regular file, a known format, readable) before any is read, so a bad part is reported
    before output starts.

    Raises
    ------
    TraceError
        No name at all, or a file that is missing, not a file, unreadable or of unknown format.
    """
    out: list[Path] = []
    for a in paths:
        p = Path(a)
        if not p.exists() and p.suffix.lower() in SUFFIXES:
            parts = rotated_parts(p)
            if parts:
                nums = [_part_key(q)[2] for q in parts]  # type: ignore[index]
                gap = next((n for i, n in enumerate(range(nums[0], nums[0] + len(nums))) if nums[i] != n), None)
                if gap is not None:
                    raise TraceError(
                        f"{p}: rotated set has no part {p.stem}_{gap:03d}{p.suffix} between {parts[0].name} and {parts[-1].name}; "
                        "name the parts to read them anyway"
                    )
                out.extend(parts)
                continue
        out.append(p)
    if not out:
        raise TraceError("no trace file given")
    keys = [_part_key(p) for p in out]
    if len(out) > 1 and all(k is not None for k in keys) and len({(k[0], k[1]) for k in keys}) == 1:  # type: ignore[index]
        out = [p for _, p in sorted(zip([k[2] for k in keys], out, strict=True))]  # type: ignore[index]
    for p in out:
        _check_file(p)
    return out


def _check_file(p: Path) -> str:
    fmt = trace_format(p)
    if p.is_dir():
        raise TraceError(f"{p}: is a directory; a trace file ({', '.join(SUFFIXES)}) is needed")
    if not p.exists():
        raise TraceError(f"{p}: trace file does not exist")
    if not p.is_file():
        raise TraceError(f"{p}: not a regular file; a trace file ({', '.join(SUFFIXES)}) is needed")
    if not os.access(p, os.R_OK):
        raise TraceError(f"cannot read trace {p}: permission denied")
    return fmt


def iter_traces(paths: Iterable[str | Path], progress: bool = False, tol: float = BACKSTEP_TOLERANCE_S) -> Iterator[Frame]:
    """Frames of several trace files (see :func:`expand_traces`) in order, as one trace.

    A file whose first timestamp is more than ``tol`` before the last one of the file before
    it is out of order (or from another recording): a :class:`TraceError` naming both.
    """
    files = expand_traces(paths)  # now: a bad part is reported before any frame is read
    if len(files) == 1:
        return iter_trace(files[0], progress=progress)
    return _iter_files(files, progress, tol)


def _iter_files(files: list[Path], progress: bool, tol: float) -> Iterator[Frame]:
    latest = -_INF
    prev: Path | None = None
    for p in files:
        first = True
        for fr in iter_trace(p, progress=progress):
            if first:
                first = False
                if fr[0] < latest - tol:
                    raise TraceError(
                        f"{p}: starts at {fr[0]:.6f}, {latest - fr[0]:.3f} s before the end of {prev} ({latest:.6f}): "
                        "files out of order or not one recording"
                    )
            if fr[0] > latest:
                latest = fr[0]
            yield fr
        prev = p


def read_messages(path: str | Path) -> Iterator[can.Message]:
    """A trace as :class:`can.Message` objects (for code that needs python-can's type)."""
    for fr in iter_trace(path):
        yield frame_to_message(fr)


class MF4Writer(can.io.MF4Writer):
    """python-can's MDF4 bus-logging writer with the file's start time at the first frame's whole
    second (python-can's own takes the wall clock at opening, so a converted or simulated
    trace would be stored relative to an unrelated instant)."""

    def __init__(self, file: str, **kwargs: Any) -> None:
        super().__init__(file, **kwargs)
        self._started = False

    def on_message_received(self, msg: can.Message) -> None:
        if not self._started and msg.timestamp is not None:
            from datetime import datetime, timezone

            start = float(int(msg.timestamp // 1))
            self._mdf.header.start_time = datetime.fromtimestamp(start, tz=timezone.utc)
            self.last_timestamp = self._start_time = start
            self._started = True
        super().on_message_received(msg)


def open_writer(path: str | Path, channel: str = "vcan0") -> can.io.MessageWriter:
    """python-can's writer for ``path``'s extension (``.log``, ``.asc``, ``.blf``, ``.mf4``)."""
    fmt = trace_format(path)
    try:
        if fmt == "log":
            return can.io.CanutilsLogWriter(str(path), channel=channel)
        if fmt == "asc":
            return can.io.ASCWriter(str(path))
        if fmt == "mf4":
            return MF4Writer(str(path))
        return can.io.BLFWriter(str(path))
    except OSError as exc:
        raise TraceError(f"cannot write trace {path}: {exc.strerror or exc}") from None


class RotatingTraceWriter:
    """Writes messages to ``OUT`` or, with rotation, ``OUT_000.ext``, ``OUT_001.ext``, ...

    A new file starts when the current one reaches ``rotate_bytes`` (as
    python-can's ``file_size()`` reports it) or spans ``rotate_s`` seconds of
    message timestamps.  Each file is complete in itself (own header and
    footer), so every standard tool opens any part of a long recording.

    Parameters
    ----------
    path
        Output path; its extension selects the format.
    rotate_bytes, rotate_s
        Rotation limits; 0 or None = no limit.  With neither, one file ``path``.
    channel
        Channel name written into candump logs when a message carries none.
    """

    def __init__(self, path: str | Path, rotate_bytes: int | None = None, rotate_s: float | None = None, channel: str = "vcan0") -> None:
        self.path = Path(path)
        trace_format(self.path)
        self.rotate_bytes = int(rotate_bytes or 0)
        self.rotate_s = float(rotate_s or 0.0)
        self.channel = channel
        self.rotating = bool(self.rotate_bytes or self.rotate_s)
        self.files: list[Path] = []
        self.frames = 0
        self._writer: can.io.MessageWriter | None = None
        self._file_t0: float | None = None
        self._open_next()

    def _open_next(self) -> None:
        if self._writer is not None:
            self._writer.stop()
        if self.rotating:
            p = self.path.with_name(f"{self.path.stem}_{len(self.files):03d}{self.path.suffix}")
        else:
            p = self.path
        self._writer = open_writer(p, self.channel)
        self.files.append(p)
        self._file_t0 = None

    def on_message_received(self, msg: can.Message) -> None:
        assert self._writer is not None
        ts = float(msg.timestamp or 0.0)
        if self.rotating and self._file_t0 is not None:
            if (self.rotate_s and ts - self._file_t0 >= self.rotate_s) or (
                self.rotate_bytes and self._writer.file_size() >= self.rotate_bytes
            ):
                self._open_next()
        if self._file_t0 is None:
            self._file_t0 = ts
        self._writer.on_message_received(msg)
        self.frames += 1

    def stop(self) -> None:
        if self._writer is not None:
            self._writer.stop()
            self._writer = None

    def __enter__(self) -> RotatingTraceWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()


def write_messages(path: str | Path, messages: Iterable[can.Message], channel: str = "vcan0") -> int:
    """Write messages with python-can's writer for ``path``'s extension; returns the count."""
    n = 0
    w = open_writer(path, channel)
    try:
        for m in messages:
            w.on_message_received(m)
            n += 1
    finally:
        w.stop()
    return n
