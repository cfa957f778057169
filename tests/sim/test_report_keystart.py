"""The key-start figure zoomed on what happens, and the pressure-over-crank-angle figure (issue 19)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
from PIL import Image

from plant_sim.cli import active_window_s


def test_active_window_ends_after_the_speed_settles() -> None:
    t = np.arange(0.0, 15.0, 0.002)
    n = np.where(t < 2.0, 425.0 * t, 850.0)  # ramps to idle over 2 s, then steady
    lo, hi = active_window_s(t, n, margin_s=0.5)
    assert lo == 0.0 and 2.3 < hi < 2.6
    assert active_window_s(t, 850.0 + 300.0 * np.sin(t))[1] == t[-1]  # never settles: all of it


def test_key_start_writes_a_zoomed_figure_and_p_theta(tmp_path: Path) -> None:
    r = subprocess.run([sys.executable, "-m", "ess.cli", "plant", "run", "--case", "key-start", "--out", str(tmp_path)], capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr
    files = json.loads(r.stdout)["files"]
    pt = Path(files["p_theta_png"])
    assert pt.name == "key-start-p-theta.png"
    for p in (Path(files["png"]), pt):
        img = np.asarray(Image.open(p).convert("RGB")).astype(int)
        assert float(np.mean(np.any(img < 200, axis=2))) > 0.02, p  # curves drawn, not an empty frame
