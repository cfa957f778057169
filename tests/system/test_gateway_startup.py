"""The supervisor's start-up path is light (issue 14, item 1: exec -> first command).

``import filterpy`` costs ~1 s of scipy (stats, linalg, ndimage) that the supervisor never uses;
:mod:`supervisor.filterpy_light` loads filterpy's own ``KalmanFilter`` without it.  These tests
run fresh interpreters, so what one test imported cannot hide what another loads."""

from __future__ import annotations

import json
import subprocess
import sys
import textwrap


def _py(code: str) -> dict:
    r = subprocess.run([sys.executable, "-c", textwrap.dedent(code)], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    return json.loads(r.stdout.strip().splitlines()[-1])


def test_the_supervisor_process_imports_no_scipy_and_no_filterpy_package():
    out = _py(
        """
        import json, sys
        import supervisor.process
        print(json.dumps({"scipy": sorted(m for m in sys.modules if m.split(".")[0] == "scipy"),
                          "filterpy": sorted(m for m in sys.modules if m.split(".")[0] == "filterpy"),
                          "numba": "numba" in sys.modules}))
        """
    )
    assert out["scipy"] == [] and not out["numba"], out
    # filterpy's KalmanFilter module and its numpy-only helpers, nothing else of the package
    assert out["filterpy"] == ["filterpy.common.helpers", "filterpy.kalman.kalman_filter"], out


def test_the_light_class_is_filterpys_class_and_behaves_as_it():
    """The same class object as a later full ``import filterpy`` gives, with the same numbers,
    and the scipy-backed part (log-likelihood) still works: it imports scipy when asked."""
    out = _py(
        """
        import json, sys
        import numpy as np
        from supervisor.filterpy_light import kalman_filter_class
        K = kalman_filter_class()
        before = "scipy.stats" in sys.modules
        def run(cls):
            kf = cls(dim_x=2, dim_z=1)
            kf.x = np.array([0.0, 1.0]); kf.F = np.array([[1.0, 0.1], [0.0, 1.0]])
            kf.H = np.array([[1.0, 0.0]]); kf.P *= 10.0; kf.R *= 0.5; kf.Q = np.eye(2) * 0.01
            for z in (0.1, 0.25, 0.29, 0.41, 0.55):
                kf.predict(); kf.update(np.array([z]))
            return [*map(float, kf.x), float(kf.P[0, 0]), float(kf.log_likelihood)]
        light = run(K)
        import filterpy.kalman
        print(json.dumps({"same": K is filterpy.kalman.KalmanFilter, "scipy_before": before,
                          "light": light, "full": run(filterpy.kalman.KalmanFilter), "repr": "dim_x" in repr(K(dim_x=1, dim_z=1))}))
        """
    )
    assert out["same"] and not out["scipy_before"] and out["repr"], out
    assert out["light"] == out["full"]


def test_after_a_full_filterpy_import_the_light_loader_takes_the_ordinary_class():
    out = _py(
        """
        import json
        import filterpy.kalman
        from supervisor.filterpy_light import kalman_filter_class
        print(json.dumps({"same": kalman_filter_class() is filterpy.kalman.KalmanFilter}))
        """
    )
    assert out["same"]
