"""filterpy's ``KalmanFilter`` without the ~1 s of scipy that ``import filterpy`` costs.

``filterpy/__init__.py`` imports every submodule, and those import ``scipy.stats``,
``scipy.linalg`` and ``scipy.ndimage`` - about 1 s of a supervisor start on a 2-core host
(``python -X importtime -c 'import supervisor.process'``), the largest part of the time from
exec to the first command after a restart (issue 14).  ``KalmanFilter`` itself needs numpy and
two small helpers (``filterpy/common/helpers.py``: numpy only) at import, and scipy only inside
``log_likelihood`` / ``likelihood`` (``filterpy.stats.logpdf``), which the supervisor never reads.

:func:`kalman_filter_class` runs filterpy's own ``kalman_filter.py`` and ``helpers.py`` - the
same source, unchanged - under their own module names, with ``logpdf`` bound to a function that
imports ``filterpy.stats`` when it is first called.  Nothing else of filterpy is loaded; a later
``import filterpy`` (a test, a notebook) is the ordinary full import and finds these two modules
already loaded, so ``filterpy.kalman.KalmanFilter`` is the same class.
"""

from __future__ import annotations

import importlib.util
import sys
import types
from pathlib import Path
from typing import Any

__all__ = ["kalman_filter_class"]

_KF = "filterpy.kalman.kalman_filter"
_HELPERS = "filterpy.common.helpers"


def _logpdf(*args: Any, **kwargs: Any) -> Any:
    """``filterpy.stats.logpdf``, imported (with scipy.stats) on its first call."""
    from filterpy.stats import logpdf

    return logpdf(*args, **kwargs)


def _exec_file(name: str, path: Path) -> types.ModuleType:
    spec = importlib.util.spec_from_file_location(name, path)
    if spec is None or spec.loader is None:  # pragma: no cover - a broken filterpy install
        raise ImportError(f"cannot load {name} from {path}")
    mod = importlib.util.module_from_spec(spec)
    sys.modules[name] = mod
    try:
        spec.loader.exec_module(mod)
    except BaseException:
        del sys.modules[name]
        raise
    return mod


def kalman_filter_class() -> type:
    """``filterpy.kalman.KalmanFilter`` (the class filterpy defines), loaded without scipy."""
    loaded = sys.modules.get(_KF)
    if loaded is not None:
        return loaded.KalmanFilter  # type: ignore[no-any-return]
    spec = importlib.util.find_spec("filterpy")  # finds the package without running its __init__
    if spec is None or not spec.submodule_search_locations:
        raise ImportError("filterpy is not installed")
    base = Path(next(iter(spec.submodule_search_locations)))
    if not ((base / "common" / "helpers.py").is_file() and (base / "kalman" / "kalman_filter.py").is_file()):
        from filterpy.kalman import KalmanFilter  # another layout of filterpy: the ordinary import

        return KalmanFilter  # type: ignore[no-any-return]
    helpers = sys.modules.get(_HELPERS) or _exec_file(_HELPERS, base / "common" / "helpers.py")
    # kalman_filter.py says `from filterpy.stats import logpdf` and `from filterpy.common import
    # pretty_str, reshape_z`: stand-ins for those two packages (and their parent) answer while it
    # runs, and are removed afterwards so that a later `import filterpy` is the real one
    stand_ins = {
        "filterpy": types.ModuleType("filterpy"),
        "filterpy.stats": types.ModuleType("filterpy.stats"),
        "filterpy.common": types.ModuleType("filterpy.common"),
    }
    stand_ins["filterpy"].__path__ = list(spec.submodule_search_locations)  # type: ignore[attr-defined]
    stand_ins["filterpy.stats"].logpdf = _logpdf  # type: ignore[attr-defined]
    stand_ins["filterpy.common"].pretty_str = helpers.pretty_str  # type: ignore[attr-defined]
    stand_ins["filterpy.common"].reshape_z = helpers.reshape_z  # type: ignore[attr-defined]
    taken = [n for n in stand_ins if n in sys.modules]
    if taken:  # some of filterpy is imported already: the ordinary import costs nothing more
        from filterpy.kalman import KalmanFilter

        return KalmanFilter  # type: ignore[no-any-return]
    sys.modules.update(stand_ins)
    try:
        mod = _exec_file(_KF, base / "kalman" / "kalman_filter.py")
    finally:
        for n in stand_ins:
            sys.modules.pop(n, None)
    return mod.KalmanFilter  # type: ignore[no-any-return]
