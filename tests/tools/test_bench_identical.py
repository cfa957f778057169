"""tools/bench/identical.py: the duty cycles' series recorded and compared (a speed change must not move them)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from tools.bench import identical


def test_a_recording_equals_itself_and_any_difference_is_named(tmp_path: Path, capsys) -> None:  # noqa: ANN001
    ref = tmp_path / "ref.npz"
    assert identical.main(["dump", str(ref), "--duration-s", "0.5", "--only", "cold-morning"]) == 0
    again = tmp_path / "again.npz"
    assert identical.main(["dump", str(again), "--duration-s", "0.5", "--only", "cold-morning"]) == 0
    assert identical.main(["compare", str(ref), str(again)]) == 0  # deterministic: bit-identical
    assert "series bit-identical" in capsys.readouterr().out

    data = dict(np.load(ref))
    key = "cold-morning|on|soc_estimate"
    assert key in data and "cold-morning|off|battery_voltage_V" in data
    data[key] = data[key] + 1e-15  # round-off in one series
    moved = tmp_path / "moved.npz"
    np.savez_compressed(moved, **data)
    assert identical.main(["compare", str(ref), str(moved)]) == 1
    assert f"DIFFERS {key}" in capsys.readouterr().out
    assert identical.main(["compare", str(ref), str(moved), "--roundoff", "soc_estimate=1e-12"]) == 0
    assert f"ROUNDOFF {key}" in capsys.readouterr().out

    meta = json.loads(str(data["meta"]))
    meta["cold-morning|on"]["metrics"]["stops"] = 99  # a figure that differs is never round-off
    data["meta"] = np.array(json.dumps(meta))
    data[key] = np.load(ref)[key]
    np.savez_compressed(moved, **data)
    assert identical.main(["compare", str(ref), str(moved), "--atol", "1"]) == 1
    assert "DIFFERS cold-morning|on metrics" in capsys.readouterr().out
