"""``ess trace export --mf4``: a trace's DBC-decoded physical signals as an ASAM MDF4 file.

What CANape, asammdf's GUI or PlotJuggler open directly: one channel group per DBC message
(acquisition name = the message, comment = its DBC comment, source = its sender), one channel
per signal named ``MESSAGE.Signal`` with the DBC unit and comment, physical values (scale and
offset applied) on the frame's time.  Value-table signals (``SUP_ESS_STATUS.EssState``,
``KeySwitch``, ``RestartReason``, ...) carry the DBC value table as an MDF value-to-text
conversion, so a reader shows ``STOPPED`` where the raw value is 4.  J1939 "not available"
is NaN (such a channel is float).  Frames a receiver would reject (wrong DLC, bad CRC) are left
out, as in ``ess trace decode --table`` (``ess trace check`` counts them).

The file's start time is the first frame's whole second (UTC); channel time is seconds from it,
so ``start_time + t`` is the frame's absolute stamp.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

import numpy as np

from ess.errors import TraceError
from ess.messages import MessageCodec, SignalDef
from tools.trace.io import Frame
from tools.trace.j1939 import dbc_frames


def _conversion(sd: SignalDef) -> dict[str, Any] | None:
    if not sd.choices:
        return None
    conv: dict[str, Any] = {}
    for i, (k, v) in enumerate(sorted(sd.choices.items())):
        conv[f"val_{i}"] = k
        conv[f"text_{i}"] = v.encode()
    conv["default"] = b""
    return conv


def export_mf4(frames: Iterable[Frame], codec: MessageCodec, out: str | Path, selection: dict[str, list[str] | None] | None = None) -> dict[str, int]:
    """Write the decoded signals of ``frames`` to ``out`` (MDF 4.10); returns samples per message.

    Parameters
    ----------
    selection
        ``{message: [signals] or None}`` as :func:`tools.trace.decode.resolve_filters` gives; None = all.
    """
    from asammdf import MDF, Signal

    names = list(selection) if selection else [md.name for md in codec.by_name.values()]
    wanted_names = set(names)
    ts: dict[str, list[float]] = {m: [] for m in names}
    raws: dict[str, list[dict[str, Any]]] = {m: [] for m in names}
    t0: float | None = None
    for fr, md in dbc_frames(frames, codec):  # by PGN and sender, following the address claims (J1939)
        m = md.name
        if m not in wanted_names:
            continue
        t, data = fr[0], fr[5]
        if len(data) != md.dlc or not codec.check_crc(md, data):
            continue
        if t0 is None:
            t0 = float(int(t // 1))
        ts[m].append(round(t - t0, 6))  # the traces' resolution: 1 us (the epoch float holds ~0.24 us)
        raws[m].append(codec.decode_raw(md, data))
    mdf = MDF(version="4.10")
    start = t0 if t0 is not None else 0.0
    mdf.header.start_time = datetime.fromtimestamp(start, tz=timezone.utc)
    counts: dict[str, int] = {}
    for m in names:
        md = codec.by_name[m]
        counts[m] = len(ts[m])
        if not ts[m]:
            continue
        tt = np.asarray(ts[m], dtype=np.float64)
        sigs = []
        wanted = (selection or {}).get(m) if selection else None
        for sd in md.signals:
            if wanted is not None and sd.name not in wanted:
                continue
            vals = [r[sd.name] for r in raws[m]]
            if any(v is None for v in vals) or not sd.is_int:
                arr = np.array([math.nan if v is None else float(v) for v in vals], dtype=np.float64)
            else:
                arr = np.array(vals, dtype=np.int64)
            sigs.append(
                Signal(
                    samples=arr,
                    timestamps=tt,
                    name=f"{m}.{sd.name}",
                    unit=sd.unit or "",
                    comment=sd.comment or "",
                    conversion=_conversion(sd),
                )
            )
        mdf.append(sigs, acq_name=m, comment=md.comment or m)
    try:
        mdf.save(str(out), overwrite=True, compression=2)  # transposed + deflate, as python-can writes bus logging
    except OSError as exc:
        raise TraceError(f"cannot write {out}: {exc.strerror or exc}") from None
    finally:
        mdf.close()
    return counts
