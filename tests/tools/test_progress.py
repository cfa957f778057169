"""The progress bar (tools.progress)."""

from __future__ import annotations

import io

from tools.progress import Progress


def test_progress_draws_only_on_a_terminal() -> None:
    quiet = io.StringIO()
    p = Progress(100, "x", stream=quiet)
    p.update(50)
    p.close()
    assert quiet.getvalue() == ""
    loud = io.StringIO()
    p = Progress(100, "x", stream=loud, enabled=True)
    p.update(50)
    p.close()
    assert "100.0%" in loud.getvalue()


class _Clock:
    def __init__(self) -> None:
        self.t = 0.0

    def __call__(self) -> float:
        return self.t


def test_plain_lines_off_a_terminal_every_few_seconds_and_once_at_the_end(monkeypatch) -> None:
    import ess.progress

    clock = _Clock()
    monkeypatch.setattr(ess.progress.time, "monotonic", clock)
    out = io.StringIO()
    p = Progress(150.0, "ess run x: ESS on", stream=out, lines=True, every_s=5.0, unit="s simulated")
    for k in range(1, 31):  # 30 s of wall time, 5 s of simulated time each second
        clock.t = float(k)
        p.update(5.0 * k)
    p.close()
    lines = out.getvalue().splitlines()
    assert lines[0] == "ess run x: ESS on: 17% 25/150 s simulated, 5.0 s"
    assert len(lines) == 6 and lines[-1] == "ess run x: ESS on: 100% 150/150 s simulated, 30.0 s"  # 5, 10, ..., 30 s; no repeat at close
    assert "\r" not in out.getvalue()


def test_a_bar_on_a_terminal_redraws_in_place_with_the_amounts() -> None:
    out = io.StringIO()
    p = Progress(20.0, "ess start --compare", stream=out, enabled=True, lines=True, unit="s simulated")
    p.update(5.0)
    p.close()
    text = out.getvalue()
    assert text.startswith("\ress start --compare [") and "100.0% 20/20 s simulated" in text and text.endswith("\n")


def test_no_progress_means_nothing() -> None:
    out = io.StringIO()
    p = Progress(10.0, "x", stream=out, enabled=False, lines=False)
    p.update(5.0)
    p.close()
    assert out.getvalue() == ""


def test_a_benchmark_reports_progress_off_a_terminal_and_keeps_stdout_json() -> None:
    """`ess bench scenario` (half a minute and more) writes plain progress lines on a non-terminal
    stderr; stdout stays one JSON document."""
    import json
    import subprocess
    import sys

    r = subprocess.run(
        [sys.executable, "-m", "ess.cli", "bench", "scenario", "--duration-s", "20"], capture_output=True, text=True, timeout=300
    )
    assert r.returncode == 0, r.stderr
    assert "ess bench scenario idle-heavy: 100% 20/20 s simulated" in r.stderr, r.stderr
    assert json.loads(r.stdout)["benchmark"] == "scenario"
