"""Where the project's data lives: the DBC and the configuration directory.

The project is installed editable into its own ``.venv`` (see README), so the
repository root is one level above this package.  ``ESS_DBC`` and
``ESS_CONFIG_DIR`` override the locations (e.g. on a gateway where the config
lives in ``/etc/ess``).
"""

from __future__ import annotations

import os
from pathlib import Path

REPO_ROOT = Path(__file__).resolve().parent.parent


def dbc_path() -> Path:
    return Path(os.environ.get("ESS_DBC", REPO_ROOT / "dbc" / "ess.dbc"))


def config_dir() -> Path:
    return Path(os.environ.get("ESS_CONFIG_DIR", REPO_ROOT / "config"))


def config_file(name: str) -> Path:
    """``config_file("plant")`` -> ``<config dir>/plant.toml``."""
    p = Path(name)
    if p.suffix == ".toml" or p.is_absolute() or len(p.parts) > 1:
        return p
    return config_dir() / f"{name}.toml"
