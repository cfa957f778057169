"""Keep numba's on-disk cache of the plant core consistent with the helper modules.

numba's ``cache=True`` keys a cached function on its own source file only: a
change in a called helper module (engine, combustion, drivetrain, electrical)
would leave a stale compiled ``core.rhs`` in ``__pycache__``.  Before the core
modules compile, :func:`invalidate_if_stale` hashes the sources the compiled
code depends on and deletes the plant's cached machine code when the hash changed.
"""

from __future__ import annotations

import hashlib
import logging
from pathlib import Path

log = logging.getLogger(__name__)

_HERE = Path(__file__).resolve().parent
_SOURCES = ("engine.py", "combustion.py", "drivetrain.py", "electrical.py", "core.py", "meanvalue.py")


def _digest() -> str:
    h = hashlib.sha256()
    for name in _SOURCES:
        h.update((_HERE / name).read_bytes())
    return h.hexdigest()


def invalidate_if_stale() -> None:
    """Delete cached numba code of plant_sim when any core source changed since it was compiled."""
    cache = _HERE / "__pycache__"
    stamp = cache / "plant_jit_sources.sha256"
    digest = _digest()
    try:
        if stamp.read_text().strip() == digest:
            return
    except OSError:
        pass
    removed = 0
    if cache.is_dir():
        for f in cache.iterdir():
            if f.suffix in (".nbi", ".nbc") and f.name.split(".")[0] in {s[:-3] for s in _SOURCES}:
                try:
                    f.unlink()
                    removed += 1
                except OSError:
                    pass
    try:
        cache.mkdir(exist_ok=True)
        stamp.write_text(digest + "\n")
    except OSError:
        log.warning("cannot write %s; numba cache consistency is not tracked", stamp)
    if removed:
        log.info("plant sources changed: removed %d stale numba cache files", removed)
