"""How a :class:`tools.monitor.state.Snapshot` looks: a Rich screen for a terminal, plain text otherwise."""

from __future__ import annotations

from typing import Any

from tools.monitor.state import Snapshot

__all__ = ["render", "plain"]


def _num(v: float | None, fmt: str, unit: str) -> str:
    return "-" if v is None else f"{format(v, fmt)} {unit}"


def _time_in_state(s: Snapshot) -> str:
    if s.time_in_state_s is None:
        return "-"
    return ("at least " if s.time_in_state_at_least else "") + f"{s.time_in_state_s:.1f} s"


def _rej(r: dict[str, int]) -> str:
    return ", ".join(f"{k} {v}" for k, v in r.items()) if r else "0"


def _age(row: Any) -> str:
    return "never" if row.age_s is None else f"{row.age_s:.3f} s" + (" STALE" if row.stale else "")


def _clock(t: float) -> str:
    """A frame time: seconds of a simulated run, or the UTC time of day of an epoch timestamp."""
    if t > 1e8:
        import datetime

        return datetime.datetime.fromtimestamp(t, datetime.timezone.utc).strftime("%Y-%m-%d %H:%M:%S.%f")[:-3] + " UTC"
    return f"{t:.3f} s"


def render(s: Snapshot, source: str, status: str = "") -> Any:
    """The whole screen as one Rich renderable."""
    from rich.console import Group
    from rich.panel import Panel
    from rich.table import Table
    from rich.text import Text

    top = Table.grid(padding=(0, 2))
    top.add_column(style="bold")
    top.add_column()
    state_style = "bold green" if s.ess_state_code in (1, 2) else "bold cyan" if s.ess_state_code in (3, 4) else "bold red" if s.ess_state_code in (7, 8, 9) else "bold yellow"
    top.add_row("ESS state", Text(s.ess_state or "- (no SUP_ESS_STATUS yet)", style=state_style))
    top.add_row("time in state", _time_in_state(s))
    top.add_row("last restart reason", s.restart_reason or "-")
    top.add_row("start phase", s.start_phase or "-")
    top.add_row("engine speed", _num(s.engine_speed_rpm, ".0f", "rpm"))
    top.add_row("battery", f"{_num(s.battery_voltage_V, '.2f', 'V')}, {_num(s.battery_current_A, '.1f', 'A')} (discharge +)")
    top.add_row("SoC estimate", "-" if s.soc_estimate is None else f"{s.soc_estimate:.3f}")
    top.add_row("ESS stops (count)", "-" if s.stop_count is None else str(s.stop_count))
    for k, line in enumerate(s.starter):
        top.add_row("starter" if k == 0 else "", line)
    for k, line in enumerate(s.operator):
        top.add_row("operator" if k == 0 else "", line)

    inh = Text("\n".join(s.inhibits) if s.inhibits else "none", style="yellow" if s.inhibits else "green")
    faults = Text("\n".join(s.faults) if s.faults else "none", style="bold red" if s.faults else "green")

    msgs = Table(title="messages", expand=False, show_edge=False, header_style="bold")
    for col, just in (("message", "left"), ("DBC period", "right"), ("rate", "right"), ("age", "right"), ("accepted", "right"), ("rejected", "left")):
        msgs.add_column(col, justify=just)
    for r in s.messages:
        msgs.add_row(
            r.name,
            f"{1000 * r.period_s:.0f} ms" if r.period_s else "-",
            "-" if r.rate_hz is None else f"{r.rate_hz:.1f} Hz",
            Text(_age(r), style="red" if r.stale else ""),
            str(r.accepted),
            Text(_rej(r.rejected), style="red" if r.rejected else ""),
        )
    head = Text(f"ess monitor - {source}   t = {_clock(s.now_s)}   frames {s.frames}   rejected {s.rejected_total}   {status}   (q quits)", style="bold")
    return Group(
        head,
        Panel(top, title="machine", title_align="left"),
        Panel(inh, title=f"stop inhibited by ({len(s.inhibits)})", title_align="left"),
        Panel(faults, title=f"active faults ({len(s.faults)})", title_align="left"),
        msgs,
    )


def plain(s: Snapshot, source: str, status: str = "") -> str:
    """The same contents as plain text lines (for a pipe or a log)."""
    lines = [
        f"ess monitor - {source}  t = {_clock(s.now_s)}  frames {s.frames}  rejected {s.rejected_total}  {status}".rstrip(),
        f"ESS state: {s.ess_state or '-'}  (time in state {_time_in_state(s)})",
        f"last restart reason: {s.restart_reason or '-'}",
        f"start phase: {s.start_phase or '-'}",
        f"engine speed: {_num(s.engine_speed_rpm, '.0f', 'rpm')}",
        f"battery: {_num(s.battery_voltage_V, '.2f', 'V')}, {_num(s.battery_current_A, '.1f', 'A')}",
        f"SoC estimate: {'-' if s.soc_estimate is None else f'{s.soc_estimate:.3f}'}",
        *[f"starter: {x}" for x in s.starter],
        *[f"operator: {x}" for x in s.operator],
        "stop inhibited by: " + ("; ".join(s.inhibits) if s.inhibits else "none"),
        "active faults: " + ("; ".join(s.faults) if s.faults else "none"),
        "messages (period, rate, age, accepted, rejected):",
    ]
    for r in s.messages:
        rate = "-" if r.rate_hz is None else f"{r.rate_hz:.1f} Hz"
        period = f"{1000 * r.period_s:.0f} ms" if r.period_s else "-"
        lines.append(f"  {r.name:<15} {period:>7} {rate:>9} {_age(r):>14} {r.accepted:>8}  {_rej(r.rejected)}")
    return "\n".join(lines)
