"""``ess trace plot``: chosen signals against time, the ESS state shaded behind them."""

from __future__ import annotations

import logging
from collections.abc import Iterable, Sequence
from pathlib import Path

from ess.messages import MessageCodec
from tools.trace.io import Frame
from tools.trace.j1939 import dbc_frames

log = logging.getLogger(__name__)

STATE_MESSAGE = "SUP_ESS_STATUS"
STATE_SIGNAL = "EssState"


def collect_series(
    frames: Iterable[Frame], codec: MessageCodec, signals: Sequence[tuple[str, str]]
) -> tuple[dict[tuple[str, str], tuple[list[float], list[float]]], list[tuple[float, int]]]:
    """Time series of ``signals`` and the EssState samples from frames a receiver would accept.

    Frames with a wrong DLC or CRC are left out; "not available" values are
    left out of their series.  Returns ``({(msg, sig): (times, values)},
    [(time, EssState raw)])``.
    """
    want: dict[str, list[tuple[str, str]]] = {}
    for m, s in signals:
        want.setdefault(m, []).append((m, s))
    series: dict[tuple[str, str], tuple[list[float], list[float]]] = {k: ([], []) for k in signals}
    states: list[tuple[float, int]] = []
    for fr, md in dbc_frames(frames, codec):  # by PGN and sender, following the address claims (J1939)
        name = md.name
        if name not in want and name != STATE_MESSAGE:
            continue
        ts, data = fr[0], fr[5]
        if len(data) != md.dlc or not codec.check_crc(md, data):
            continue
        vals = codec.decode_raw(md, data)
        if name == STATE_MESSAGE and vals.get(STATE_SIGNAL) is not None:
            states.append((ts, int(vals[STATE_SIGNAL])))  # type: ignore[arg-type]
        for key in want.get(name, ()):
            v = vals[key[1]]
            if v is not None:
                series[key][0].append(ts)
                series[key][1].append(float(v))
    return series, states


def state_intervals(samples: Sequence[tuple[float, int]], t_end: float | None = None) -> list[tuple[float, float, int]]:
    """Merge EssState samples into ``(t_start, t_end, state)`` intervals.

    Each state holds from its first sample until the next different one; the
    last interval ends at ``t_end`` (default: the last sample).
    """
    out: list[tuple[float, float, int]] = []
    if not samples:
        return out
    t0, cur = samples[0]
    for t, s in samples[1:]:
        if s != cur:
            out.append((t0, t, cur))
            t0, cur = t, s
    out.append((t0, max(t_end if t_end is not None else samples[-1][0], t0), cur))
    return out


def plot_trace(
    frames: Iterable[Frame],
    codec: MessageCodec,
    signals: Sequence[tuple[str, str]],
    out_png: str | Path,
    title: str = "",
    relative: bool = True,
) -> dict[str, object]:
    """Write a PNG with one axis per signal, sharing time, ESS state shaded.

    Returns a summary: samples per signal, the state intervals drawn.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Patch

    series, states = collect_series(frames, codec, signals)
    t_all = [t for ts, _ in series.values() for t in (ts[:1] + ts[-1:])] + [t for t, _ in states[:1] + states[-1:]]
    t0 = min(t_all) if (t_all and relative) else 0.0
    t_end = max(t_all) if t_all else None
    intervals = state_intervals(states, t_end)
    choices = codec.by_name[STATE_MESSAGE].signals[codec.by_name[STATE_MESSAGE].signal_names.index(STATE_SIGNAL)].choices or {}
    cmap = plt.get_cmap("tab10")
    fig, axes = plt.subplots(len(signals), 1, sharex=True, figsize=(11, 1.0 + 2.0 * len(signals)), squeeze=False)
    for ax, key in zip(axes[:, 0], signals, strict=True):
        m, s = key
        sd = codec.by_name[m].signals[codec.by_name[m].signal_names.index(s)]
        for a, b, st in intervals:
            ax.axvspan(a - t0, b - t0, color=cmap(st % 10), alpha=0.18, linewidth=0)
        ts, vs = series[key]
        ax.step([t - t0 for t in ts], vs, where="post", linewidth=0.9, color="black")
        ax.set_ylabel(f"{s}\n[{sd.unit}]" if sd.unit else s, fontsize=8)
        ax.grid(True, alpha=0.3)
        if sd.choices:
            ks = sorted(sd.choices)
            ax.set_yticks(ks, [sd.choices[k] for k in ks], fontsize=6)
    seen = sorted({st for _, _, st in intervals})
    if seen:
        handles = [Patch(color=cmap(st % 10), alpha=0.35, label=choices.get(st, str(st))) for st in seen]
        axes[0, 0].legend(handles=handles, loc="upper right", fontsize=7, ncol=min(5, len(handles)), title=f"{STATE_MESSAGE}.{STATE_SIGNAL}", title_fontsize=7)
    axes[-1, 0].set_xlabel(f"time [s]{f' from {t0:.6f}' if relative and t0 else ''}")
    if title:
        fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    fig.savefig(str(out_png), dpi=110)
    plt.close(fig)
    return {
        "png": str(out_png),
        "samples": {f"{m}.{s}": len(series[(m, s)][0]) for m, s in signals},
        "state_intervals": [(a, b, choices.get(st, str(st))) for a, b, st in intervals],
    }
