"""The wheel runs without the source tree (issue 14, item 4).

``pip wheel --no-deps`` of the checkout; a fresh virtual environment in ``tmp_path`` (outside
the checkout, created ``--without-pip``); the wheel installed into it by the project venv's pip
(``pip --python FRESH install --no-deps --no-index``: nothing is downloaded); its dependencies
(python-can, numpy, ...) come from the project venv through one ``.pth`` line, so the test needs
no network either.  The wheel's own copy of ``ess`` comes first on ``sys.path``, and the test
checks that it is that copy - not the checkout - that runs.  Then, from a directory outside the
checkout, with ``ESS_CONFIG_DIR`` on a copy of the installed default configuration:
``ess config check`` and a short ``ess supervisor`` run (virtual bus, a state directory).

Building the wheel uses pip's build isolation (setuptools from the configured index or
find-links, as ``make venv`` does)."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import sysconfig
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]

pytestmark = pytest.mark.slow


def _run(argv: list[str], **kw) -> subprocess.CompletedProcess[str]:
    return subprocess.run(argv, capture_output=True, text=True, timeout=600, **kw)


@pytest.fixture(scope="module")
def installed(tmp_path_factory) -> tuple[Path, Path]:
    """(the fresh venv, a config copy) with the wheel installed."""
    tmp = tmp_path_factory.mktemp("wheel")
    dist = tmp / "dist"
    r = _run([sys.executable, "-m", "pip", "wheel", "--no-deps", "--quiet", "-w", str(dist), str(ROOT)])
    assert r.returncode == 0, r.stderr[-3000:]
    (wheel,) = dist.glob("ess_stop_start-*.whl")
    venv = tmp / "venv"
    r = _run([sys.executable, "-m", "venv", "--without-pip", str(venv)])
    assert r.returncode == 0, r.stderr
    py = venv / "bin" / "python"
    r = _run([sys.executable, "-m", "pip", "--python", str(py), "install", "--no-deps", "--no-index", "--quiet", str(wheel)])
    assert r.returncode == 0, r.stderr[-3000:]
    site = Path(_run([str(py), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"]).stdout.strip())
    (site / "_project_deps.pth").write_text(sysconfig.get_paths()["purelib"] + "\n")
    cfg = tmp / "etc-ess"
    shutil.copytree(venv / "share" / "ess" / "config", cfg)
    return venv, cfg


def _env(cfg: Path, **extra: str) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if not k.startswith(("ESS_", "PYTHON", "VIRTUAL_ENV"))}
    return {**env, "ESS_CONFIG_DIR": str(cfg), **extra}


def test_the_wheel_carries_the_dbc_and_the_configuration(installed):
    venv, _ = installed
    share = venv / "share" / "ess"
    assert (share / "dbc" / "ess.dbc").read_bytes() == (ROOT / "dbc" / "ess.dbc").read_bytes()
    assert sorted(p.name for p in (share / "config").glob("*.toml")) == sorted(p.name for p in (ROOT / "config").glob("*.toml"))
    assert (share / "deploy" / "ess-supervisor.service").is_file()


def test_installed_ess_runs_from_the_wheel_not_the_checkout(installed, tmp_path):
    venv, cfg = installed
    r = _run([str(venv / "bin" / "python"), "-c", "import ess, ess.paths as p; print(ess.__file__); print(p.dbc_path()); print(p.data_root())"], cwd=tmp_path, env=_env(cfg))
    assert r.returncode == 0, r.stderr
    ess_file, dbc, root = r.stdout.split()
    assert not Path(ess_file).is_relative_to(ROOT) and Path(ess_file).is_relative_to(venv)
    assert Path(dbc) == venv / "share" / "ess" / "dbc" / "ess.dbc" and Path(root) == venv / "share" / "ess"


def test_config_check_and_a_short_supervisor_run_against_a_config_copy(installed, tmp_path):
    venv, cfg = installed
    ess = str(venv / "bin" / "ess")
    r = _run([ess, "config", "check"], cwd=tmp_path, env=_env(cfg))
    assert r.returncode == 0, r.stderr
    assert str(cfg / "node.toml") in r.stdout and "ess.dbc" in r.stdout
    summary = tmp_path / "sup.json"
    r = _run(
        [ess, "--log-level", "INFO", "supervisor", "--mode", "realtime", "--max-wall-s", "1", "--state-dir", str(tmp_path / "state"), "--summary", str(summary)],
        cwd=tmp_path,
        env=_env(cfg),
    )
    assert r.returncode == 0, r.stderr[-3000:]
    s = json.loads(summary.read_text())
    assert s["hellos"] >= 10 and s["send_errors"] == 0  # 1 s of safe hellos at 50 ms on the virtual bus
    assert "state file" in r.stderr and "first start" in r.stderr


def test_config_check_fails_where_the_supervisor_would(installed, tmp_path):
    venv, cfg = installed
    ess = str(venv / "bin" / "ess")
    env = _env(cfg, ESS_DBC=str(tmp_path / "missing.dbc"))
    check = _run([ess, "config", "check"], cwd=tmp_path, env=env)
    assert check.returncode != 0 and "missing.dbc" in check.stderr and "Traceback" not in check.stderr
    run = _run([ess, "supervisor", "--max-wall-s", "0.5"], cwd=tmp_path, env=env)
    assert run.returncode == check.returncode and "missing.dbc" in run.stderr and "Traceback" not in run.stderr, run.stderr


def test_the_units_exec_start_form_runs_from_the_wheel(installed, tmp_path):
    """deploy/ess-supervisor.service starts ``python -m supervisor.process`` (not the ``ess``
    front end): that form, from the installed wheel, with the unit's --warm-restart."""
    venv, cfg = installed
    summary = tmp_path / "sup.json"
    argv = [str(venv / "bin" / "python"), "-m", "supervisor.process", "--log-level", "INFO", "--mode", "realtime", "--warm-restart"]
    r = _run([*argv, "--max-wall-s", "1", "--state-dir", str(tmp_path / "state"), "--summary", str(summary)], cwd=tmp_path, env=_env(cfg))
    assert r.returncode == 0, r.stderr[-3000:]
    s = json.loads(summary.read_text())
    assert s["hellos"] >= 10 and s["worker_generation"] == 0
    assert "scipy" not in _run([str(venv / "bin" / "python"), "-c", "import sys, supervisor.process; print(sorted(sys.modules))"], cwd=tmp_path, env=_env(cfg)).stdout
