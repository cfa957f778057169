"""``ess trace decode``: frames as text, decoded with the project's DBC.

Line format (one frame a line)::

    1700000000.002000 PLANT_CRANK      Crc=77 Counter=1 CrankSync=0 CrankAngle=360.0000 ...

Values are physical (scale and offset applied) with as many decimals as the
signal's scale has, value-table signals print their name (``EssState=STOPPED``),
J1939 "not available" prints ``NA``.  Frames the receive path would reject
carry a flag (``!bad_crc``, ``!wrong_dlc``, ``!out_of_range(Signal)``); unknown
identifiers print their hex payload.  Messages match the DBC by J1939 PGN and
sender, and J1939's own PGNs print decoded (:class:`FrameFormatter`,
:mod:`tools.trace.j1939`)::

    1700000000.000000 AddressClaimed   sa=39 NAME=0xA0008000FFE00002(SUPERVISOR) aac=1 ig=2 ... id=2
    1700000000.350000 DM1              sa=39(SUPERVISOR) via=TP.BAM size=18 lamps=amber_warning dtcs=4: SPN=520192 FMI=31 OC=1 "Starter lockout: ..."; ...

A 1-hour trace has millions of frames, too many to print through cantools'
per-signal decoding (``ess bench trace`` times it), so the formatter of
each message is generated once from the codec's signal definitions (shifts,
masks, scale, offset as in :meth:`~ess.messages.MessageCodec.decode_raw`) and
compiled; ``tests/tools/test_trace_decode.py`` checks it against ``decode_raw``.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Sequence
from typing import IO

from ess.errors import UserError
from ess.e2e import e2e_crc
from ess.j1939.ids import PGN_ADDRESS_CLAIMED, PGN_TP_CM, PGN_TP_DT, parse_id
from ess.j1939.tp import TpMessage
from ess.messages import MessageCodec, MessageDef, SignalDef
from tools.trace.fast import compile_range_checks
from tools.trace.io import DATA, ERROR, REMOTE, Frame
from tools.trace.j1939 import J1939_PGNS, PGN_LABELS, J1939Context, describe, describe_message, pgn_text
from tools.trace.j1939 import context as j1939_context

Formatter = Callable[[int], str]


def decimals(s: SignalDef) -> int:
    """Decimals that show every step of the signal's scale (0.0125 -> 4)."""
    if s.is_int:
        return 0
    for d in range(0, 10):
        if abs(round(s.scale * 10**d) - s.scale * 10**d) < 1e-9 and abs(round(s.offset * 10**d) - s.offset * 10**d) < 1e-9:
            return d
    return 6


def _signal_expr(md: MessageDef, s: SignalDef, var: str, lines: list[str], ns: dict[str, object]) -> str:
    """Append the statements that decode ``s`` into ``var``; return its f-string field."""
    lines.append(f"    {var} = (w >> {s.start}) & {s.mask}")
    na = not md.protected and s.length >= 2  # J1939 not available: all ones, as decode_raw
    if na:
        lines.append(f"    {var}_na = {var} == {s.mask}")
    if s.signed:
        lines.append(f"    if {var} >> {s.length - 1}: {var} -= {1 << s.length}")
    if s.choices:
        tname = f"_ch_{var}"
        ns[tname] = dict(s.choices)
        val = f"{tname}.get({var}, {var})"
    elif s.is_int:
        val = f"int({var} * {s.scale!r} + {s.offset!r})" if (s.scale != 1 or s.offset != 0) else var
    else:
        val = f"format({var} * {s.scale!r} + {s.offset!r}, '.{decimals(s)}f')"
    if na:
        return f"{{'NA' if {var}_na else {val}}}"
    return f"{{{val}}}"


def compile_formatter(md: MessageDef, signals: Sequence[str] | None = None) -> Formatter:
    """A function ``word -> "Sig=value Sig=value ..."`` for message ``md``.

    ``word`` is the payload as a little-endian integer; ``signals`` restricts
    and orders the output (default: all, in DBC order).
    """
    sigs = md.signals if signals is None else tuple(next(s for s in md.signals if s.name == n) for n in signals)
    lines = ["def fmt(w):"]
    ns: dict[str, object] = {}
    fields = []
    for i, s in enumerate(sigs):
        fields.append(f"{s.name}=" + _signal_expr(md, s, f"r{i}", lines, ns))
    body = " ".join(fields).replace('"', '\\"')
    lines.append(f'    return f"{body}"')
    src = "\n".join(lines)
    exec(compile(src, f"<formatter {md.name}>", "exec"), ns)  # noqa: S102 - generated from the DBC above
    return ns["fmt"]  # type: ignore[return-value]


def resolve_filters(codec: MessageCodec, messages: Sequence[str] | None, signals: Sequence[str] | None) -> dict[str, list[str] | None]:
    """Selected ``{message: [signals] or None (all)}`` from ``--message``/``--signal`` options.

    A signal is ``MSG.Sig`` or a bare ``Sig`` (every message that has it).
    Message names are exact DBC names or hex identifiers (``0x18FF2127``).

    Raises
    ------
    UserError
        An unknown message or signal name.
    """
    sel: dict[str, list[str] | None] = {}
    for m in messages or ():
        name = m
        if m.lower().startswith("0x"):
            try:
                md = codec.by_id.get(int(m, 16))
            except ValueError:
                md = None
            if md is None:
                raise UserError(f"no DBC message has identifier {m}")
            name = md.name
        elif m not in codec.by_name:
            raise UserError(f"unknown message {m!r}; known: {', '.join(codec.by_name)}")
        sel.setdefault(name, None)
    for sg in signals or ():
        if "." in sg:
            mname, sname = sg.split(".", 1)
            md = codec.by_name.get(mname)
            if md is None:
                raise UserError(f"unknown message {mname!r} in {sg!r}")
            if sname not in md.signal_names:
                raise UserError(f"message {mname} has no signal {sname!r}; it has {', '.join(md.signal_names)}")
            hits = [mname]
        else:
            sname = sg
            hits = [n for n, md in codec.by_name.items() if sg in md.signal_names and (not messages or n in sel)]
            if not hits:
                raise UserError(f"no {'selected ' if messages else ''}message has a signal {sg!r}")
        for mname in hits:
            cur = sel.get(mname)
            if cur is None:
                sel[mname] = [sname]
            elif sname not in cur:
                cur.append(sname)
    return sel


class FrameFormatter:
    """Formats frames as decode lines, with optional message/signal selection.

    J1939 (:mod:`tools.trace.j1939`): DBC messages match by PGN and sender (a standard PGN from any
    address, a proprietary one from where its node claimed); the line names the sender
    (``sa=128(SUPERVISOR)`` after the message name) once the trace holds address claims or when the
    frame does not come from the DBC's address - a trace without claims, from the DBC's addresses,
    decodes as before.  Address claims, requests, acknowledgements, TP.CM/TP.DT, DM1/DM2, SOFT and
    CI print decoded; a TP session's reassembled message follows its last packet on a line of its
    own (``DM1 ... via=TP.BAM``), a dropped session on a ``TP.drop`` line.  With a selection only
    the selected DBC messages print (claims still steer the matching).
    """

    def __init__(self, codec: MessageCodec, selection: dict[str, list[str] | None] | None = None, relative_to: float | None = None, j1939: J1939Context | None = None) -> None:
        self.codec = codec
        self.selection = selection or None
        self.relative_to = relative_to
        self.j = j1939 or j1939_context(codec)
        self._range = compile_range_checks(codec)
        self._compiled: dict[str, Formatter] = {}
        self._fmt: dict[int, tuple[MessageDef, Formatter, str, int] | None] = {}
        for fid, md in codec.by_id.items():
            self._fmt[fid] = self._entry(fid, md, fid)

    def _entry(self, fid: int, md: MessageDef, data_id: int) -> tuple[MessageDef, Formatter, str, int] | None:
        if self.selection is not None and md.name not in self.selection:
            return None
        fmt = self._compiled.get(md.name)
        if fmt is None:
            fmt = self._compiled[md.name] = compile_formatter(md, None if self.selection is None else self.selection[md.name])
        label = f"{md.name:<16}"
        if self.j.book.active or fid != md.frame_id:
            label += " " + self.j.book.label(fid & 0xFF)
        return (md, fmt, label, data_id)

    def line(self, fr: Frame) -> str | None:
        """The decode line of ``fr`` (several lines when it completes a TP message), or None when
        the selection excludes it."""
        ts, fid, ext, kind, dlc, data = fr
        t = ts - self.relative_to if self.relative_to is not None else ts
        if ext and kind == DATA:
            try:
                e = self._fmt[fid]
            except KeyError:
                pgn = (fid >> 8) & 0x3FFFF
                if pgn & 0xFF00 < 0xF000:
                    pgn &= 0x3FF00
                if pgn in J1939_PGNS:
                    return self._j1939_line(t, ts, fid, pgn, data)
                m = self.j.resolver.match(fid)
                e = self._fmt[fid] = None if m is None else self._entry(fid, m.md, m.data_id)
                if e is None and m is not None:
                    return None  # a DBC message the selection excludes
        else:
            e = None
        if e is None:
            if self.selection is not None:
                return None
            ident = f"{fid:08X}" if ext else f"{fid:03X}"
            if kind == ERROR:
                return f"{t:.6f} {'ERROR FRAME':<16}"
            if kind == REMOTE:
                return f"{t:.6f} {'REMOTE ' + ident:<16} dlc={dlc}"
            return f"{t:.6f} {'unknown ' + ident:<16} {data.hex(' ').upper()}"
        md, fmt, label, data_id = e
        if dlc != md.dlc or len(data) != md.dlc:
            return f"{t:.6f} {label} {data.hex(' ').upper()} !wrong_dlc({dlc})"
        w = int.from_bytes(data, "little")
        text = fmt(w)
        if md.protected and data[0] != e2e_crc(data_id, data):
            return f"{t:.6f} {label} {text} !bad_crc"
        bad = self._range[md.frame_id](w)
        if bad is not None:
            return f"{t:.6f} {label} {text} !out_of_range({bad})"
        return f"{t:.6f} {label} {text}"

    def _j1939_line(self, t: float, ts: float, fid: int, pgn: int, data: bytes) -> str | None:
        j = self.j
        jid = parse_id(fid)
        data = bytes(data)
        label, text = describe(pgn, jid.sa, jid.da, data, j.project, j.book)  # before the claim is taken: the sender as it was
        if pgn == PGN_ADDRESS_CLAIMED:
            j.book.on_claim(jid.sa, data, ts, None)
            j.book.findings.clear()  # check counts these; decode only prints
            self._fmt.clear()  # senders moved: every identifier is matched again (claims change only here)
        lines = [f"{t:.6f} {label:<16} {text}"]
        if pgn in (PGN_TP_CM, PGN_TP_DT):
            for ev in j.tp.feed(fid, data, ts, None):
                te = ev.t_end if isinstance(ev, TpMessage) else ev.t
                te = te - self.relative_to if self.relative_to is not None else te
                if isinstance(ev, TpMessage):
                    body = describe_message(ev.pgn, ev.sa, ev.da, ev.data, j.project, j.book)
                    lab = PGN_LABELS.get(ev.pgn, f"PGN {ev.pgn}")
                    to = "" if ev.da == 0xFF else f" da={ev.da}"
                    lines.append(f"{te:.6f} {lab:<16} {j.book.label(ev.sa)}{to} via=TP.{ev.kind.upper()} size={len(ev.data)} {body}")
                else:
                    to = "" if ev.da == 0xFF else f" da={ev.da}"
                    lines.append(f"{te:.6f} {'TP.drop':<16} {j.book.label(ev.sa)}{to} pgn={pgn_text(ev.pgn)} {ev.reason}: {ev.detail}")
            j.tp.findings.clear()
        if self.selection is not None:
            return None
        return "\n".join(lines)


def write_lines(frames: Iterable[Frame], fmt: FrameFormatter, out: IO[str], limit: int | None = None) -> int:
    """Write the decode lines of ``frames``; returns the number of lines."""
    n = 0
    buf: list[str] = []
    line = fmt.line
    for fr in frames:
        s = line(fr)
        if s is None:
            continue
        buf.append(s)
        n += 1 if "\n" not in s else s.count("\n") + 1
        if len(buf) >= 4096:
            out.write("\n".join(buf))
            out.write("\n")
            buf.clear()
        if limit is not None and n >= limit:
            break
    if buf:
        out.write("\n".join(buf))
        out.write("\n")
    return n


def write_table(
    frames: Iterable[Frame],
    codec: MessageCodec,
    selection: dict[str, list[str] | None],
    out: IO[str],
    csv: bool = False,
    relative_to: float | None = None,
    limit: int | None = None,
) -> int:
    """A signal table: one column per selected signal, one row per frame of a selected message.

    Each row holds the latest value of every column (sample and hold); cells
    not received yet are empty.  Messages match by PGN and sender as in :class:`FrameFormatter`
    (a standard PGN only from the DBC's address, so one column holds one sender).  Frames that fail DLC or CRC are skipped (they
    would not be accepted by a receiver) - ``ess trace check`` reports them.
    """
    cols: list[tuple[str, str]] = []
    for mname, sigs in selection.items():
        md = codec.by_name[mname]
        cols.extend((mname, sn) for sn in (md.signal_names if sigs is None else sigs))
    index = {c: i for i, c in enumerate(cols)}
    units = {c: codec.by_name[c[0]].signals[codec.by_name[c[0]].signal_names.index(c[1])].unit for c in cols}
    sdefs = {c: codec.by_name[c[0]].signals[codec.by_name[c[0]].signal_names.index(c[1])] for c in cols}
    j = j1939_context(codec)
    heads = ["time_s"] + [f"{m}.{s}" + (f" [{units[(m, s)]}]" if units[(m, s)] else "") for m, s in cols]
    width = [max(12, len(h)) for h in heads]
    sep = "," if csv else " "

    def row(cells: list[str]) -> str:
        if csv:
            return ",".join(cells)
        return sep.join(c.rjust(w) for c, w in zip(cells, width, strict=True))

    out.write(row(heads) + "\n")
    cur = [""] * len(cols)
    n = 0
    for ts, fid, ext, kind, dlc, data in frames:
        if not ext or kind != DATA:
            continue
        if (fid >> 16) & 0xFF == 0xEE:  # Address Claimed (PGN 60928): where the senders are now
            j.book.on_claim(fid & 0xFF, bytes(data), ts, None)
            continue
        hit = j.resolver.match(fid)
        if hit is None or hit.key != hit.md.name or hit.md.name not in selection:
            continue  # not a selected message, or a standard PGN from another sender than the DBC's
        m = hit.md.name
        md = hit.md
        if len(data) != md.dlc or not codec.check_crc(md, data):
            continue
        vals = codec.decode_raw(md, data)
        for (mm, sn), i in index.items():
            if mm == m:
                v = vals[sn]
                sd = sdefs[(mm, sn)]
                if v is None:
                    cur[i] = "NA"
                elif sd.choices and int(v) in sd.choices:
                    cur[i] = sd.choices[int(v)]
                elif isinstance(v, int):
                    cur[i] = str(v)
                else:
                    cur[i] = f"{v:.{decimals(sd)}f}"
        t = ts - relative_to if relative_to is not None else ts
        out.write(row([f"{t:.6f}", *cur]) + "\n")
        n += 1
        if limit is not None and n >= limit:
            break
    return n
