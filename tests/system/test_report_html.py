"""``ess run`` and ``ess start --compare`` as a user runs them: progress on stderr, the headline
table, the decision log, and the single-file HTML reports rendered in headless Chromium (Debian
package ``chromium``) - the plots are there (Plotly drew its SVG) and the screenshot shows them."""

from __future__ import annotations

import re
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

pytestmark = pytest.mark.slow
ESS = [sys.executable, "-m", "ess.cli"]


def _long_numbers(text: str) -> list[str]:
    """Decimal numbers with more than 3 significant digits (what people should not have to read)."""
    return [n for n in re.findall(r"\d+\.\d+", text) if len(n.replace(".", "").lstrip("0")) > 3]


def _chromium() -> str:
    exe = shutil.which("chromium") or shutil.which("chromium-browser")
    assert exe, "headless Chromium is needed (Debian package chromium; .ci/run installs it)"
    return exe


def _chrome(html: Path, tmp: Path, *mode: str) -> subprocess.CompletedProcess:
    argv = [
        _chromium(), "--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking", "--disable-component-update",
        "--disable-sync", "--no-first-run", f"--user-data-dir={tmp / 'chrome-profile'}", "--virtual-time-budget=10000", *mode, html.as_uri(),
    ]  # fmt: skip
    return subprocess.run(argv, capture_output=True, text=True, timeout=180, cwd=tmp)


def _rendered(html: Path, tmp: Path, colours: dict[str, tuple[int, int, int]], height: int) -> dict[str, int]:
    """Check the page offline: no external script; Plotly's SVG in the DOM; the screenshot's pixels."""
    text = html.read_text()
    assert not re.search(r"<script[^>]+src=", text), "the page loads a script from elsewhere"
    assert "plotly" in text.lower() and len(text) > 1_000_000  # plotly.js is inside
    dom = _chrome(html, tmp, "--dump-dom")
    assert dom.returncode == 0, dom.stderr[-2000:]
    assert dom.stdout.count('class="main-svg"') >= 2, "Plotly drew no figure"
    shot = tmp / f"{html.stem}.png"
    r = _chrome(html, tmp, f"--screenshot={shot}", f"--window-size=1280,{height}")
    assert r.returncode == 0 and shot.exists(), r.stderr[-2000:]
    img = np.asarray(Image.open(shot).convert("RGB")).astype(int)
    assert img.shape[:2] == (height, 1280)
    nonwhite = float(np.mean(np.any(img < 235, axis=2)))
    assert nonwhite > 0.15, f"the screenshot is nearly blank ({100 * nonwhite:.1f} % not white)"
    found = {name: int(np.sum(np.all(np.abs(img - np.array(rgb)) <= 12, axis=2))) for name, rgb in colours.items()}
    return found


def test_ess_run_talks_and_its_html_report_renders(tmp_path: Path) -> None:
    out = tmp_path / "run"
    r = subprocess.run([*ESS, "run", "demo-short", "--duration-s", "60", "--out", str(out)], capture_output=True, text=True, timeout=900)
    assert r.returncode == 0, r.stderr
    # progress off a terminal: plain lines, the last of each run at 100 %
    assert re.search(r"^ess run demo-short: ESS on : 100% 60/60 s simulated, [\d.]+ s$", r.stderr, re.M), r.stderr
    assert re.search(r"^ess run demo-short: ESS off: 100% 60/60 s simulated", r.stderr, re.M), r.stderr
    # the headline, rounded for people
    assert re.search(r"engine stops\s+1\s+0", r.stdout) and re.search(r"restarts\s+1\s+0", r.stdout), r.stdout
    assert re.search(r"failed restarts\s+0", r.stdout) and "fuel saved" in r.stdout and "minimum battery voltage" in r.stdout
    assert re.search(r"simulated time\s+60 s", r.stdout) and _long_numbers(r.stdout.split("/tmp")[0]) == [], r.stdout
    # the decision log beside the report, the report linking it
    dec = (out / "decisions.log").read_text()
    assert re.search(r"^\s+\d+\.\d{3} s  IDLE_COUNTDOWN -> STOPPING: stop: lock lever engaged", dec, re.M), dec
    assert "STOPPED -> CRANKING: lock lever released" in dec
    assert "[decisions.log](decisions.log)" in (out / "report.md").read_text()
    found = _rendered(out / "report.html", tmp_path, {"state STOPPED": (49, 130, 189), "state RUNNING": (161, 217, 155), "battery ESS on": (220, 20, 60)}, 2600)
    assert all(n > 200 for n in found.values()), found


def test_start_compare_html_renders(tmp_path: Path) -> None:
    out = tmp_path / "start"
    r = subprocess.run([*ESS, "start", "--compare", "--duration-s", "3", "--out", str(out)], capture_output=True, text=True, timeout=900)
    assert r.returncode == 0, r.stderr
    assert re.search(r"^ess start --compare: 100% 12/12 s simulated", r.stderr, re.M), r.stderr
    assert "Conditions: engine and ambient 25 degC, battery SoC 0.85, 3 s per start." in (out / "start_compare.md").read_text()
    colours = {"traditional": (31, 119, 180), "proposed": (255, 127, 14), "inverse-only": (44, 160, 44), "pi-only": (214, 39, 40)}
    found = _rendered(out / "start_compare.html", tmp_path, colours, 1500)
    assert all(n > 100 for n in found.values()), found
