"""State estimation for the supervisor (filterpy).

* :class:`CrankKalman` - crank angle, speed and acceleration from the quantised
  60-2 tooth-wheel angle.  The inverse model (eq. (42)) and the adaptive law
  (eq. (43)-(49)) use its estimates, never the plant's true states.
* :class:`SocEstimator` - state of charge from battery current and terminal
  voltage with the OCV map (eq. (39)-(40)); the supervisor never sees the
  plant's true SoC.

Both are pure and clock-free: time comes from the measurement timestamps.

How the tooth signal is used
----------------------------
The bus carries the angle of the last tooth edge the ECU saw (0-720 deg after
cam sync, NaN before).  Sampled at the control rate that is a staircase, and
treating every sample as "angle = staircase value" would give a sawtooth error
of a full tooth pitch that is anything but white noise.  The filter instead uses
what a tooth signal really says:

* when the value changes, an edge happened during the last sample interval, so
  the angle now is the edge angle plus the distance travelled since - on average
  half of ``omega * dt`` (clipped to the next tooth), with the variance of a
  uniform delay (``(omega dt)^2 / 12``) plus the wheel's tooth spacing error;
* when it does not change, the crank has not reached the next edge (one pitch
  on, three pitches across the missing-tooth gap): a predicted angle beyond that
  edge is pulled back to it (and one behind the last edge forward to it), which
  is what brings the speed estimate down to zero when the engine stops;
* no tooth for ``standstill_timeout_s`` means the crank is at rest (speed and
  acceleration set to zero), and the speed is projected onto omega >= 0 (the
  crank is never driven backwards);
* the 720 deg wrap is removed by unwrapping each reading against the prediction;
* the ECU's tooth-period speed on the bus is computed from exact edge times
  and is far better than anything a 2 ms sample of the tooth angle can give at
  speed, so it is fused as a second measurement of omega when available;
* before sync (NaN) the filter is not running; ``speed_hint_rpm`` (the bus speed
  signal) seeds the speed when sync arrives.
"""

from __future__ import annotations

import bisect
import logging
import math
from dataclasses import dataclass

import numpy as np

# filterpy's KalmanFilter without `import filterpy`'s ~1 s of scipy (supervisor/filterpy_light.py)
from supervisor.filterpy_light import kalman_filter_class

from ess import frozen
from supervisor.params import BatteryModel, CrankKalmanSettings, SocEstimatorSettings

KalmanFilter = kalman_filter_class()

__all__ = ["CrankEstimate", "CrankKalman", "SocEstimate", "SocEstimator", "ocv_V", "soc_from_ocv", "docv_dsoc_V"]

log = logging.getLogger(__name__)

_CYCLE = 4.0 * math.pi  # 720 deg


@dataclass(frozen=True)
class CrankEstimate:
    """Filtered crank state; ``synced`` False means angle and acceleration are unknown."""

    t_s: float
    synced: bool
    theta_deg: float  # 0-720, NaN before sync
    omega_rad_s: float
    alpha_rad_s2: float
    omega_std_rad_s: float

    @property
    def speed_rpm(self) -> float:
        return self.omega_rad_s * 30.0 / math.pi


def _white_jerk_q(dt: float, psd: float) -> np.ndarray:
    """Discrete process noise of a constant-acceleration model driven by white jerk."""
    return psd * np.array(
        [
            [dt**5 / 20.0, dt**4 / 8.0, dt**3 / 6.0],
            [dt**4 / 8.0, dt**3 / 3.0, dt**2 / 2.0],
            [dt**3 / 6.0, dt**2 / 2.0, dt],
        ]
    )


def _inv_small(s: np.ndarray) -> np.ndarray:
    """Closed-form inverse of the 1x1 or 2x2 innovation covariance (numpy.linalg.inv, with its
    errstate context and LAPACK call, was a third of the control loop)."""
    if s.shape[0] == 1:
        return np.array([[1.0 / s[0, 0]]])
    a, b, c, d = s[0, 0], s[0, 1], s[1, 0], s[1, 1]
    det = a * d - b * c
    return np.array([[d / det, -b / det], [-c / det, a / det]])


_H_ANGLE = np.array([[1.0, 0.0, 0.0]])
_H_SPEED = np.array([[0.0, 1.0, 0.0]])
_H_BOTH = np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])


class CrankKalman:
    """Kalman filter on [theta, omega, alpha] (rad, rad/s, rad/s^2) from the tooth angle.

    Parameters
    ----------
    settings
        ``[crank_kf]`` of ``config/controllers.toml``.
    """

    def __init__(self, settings: CrankKalmanSettings) -> None:
        self.s = settings
        self._pitch = math.radians(settings.tooth_pitch_deg)
        self._floor_var = math.radians(settings.edge_noise_floor_deg) ** 2
        self.kf = KalmanFilter(dim_x=3, dim_z=1)
        self.kf.H = _H_ANGLE
        # One update per step with the angle and/or the bus speed stacked (dim_z 1 or 2,
        # independent noises: the same result as sequential scalar updates, one call);
        # the innovation covariance is inverted in closed form.
        self.kf.inv = _inv_small
        self._dt_cached = math.nan
        self._F = np.eye(3)
        self._Q_unit = np.zeros((3, 3))
        self._Q = np.zeros((3, 3))
        self._z1, self._r1 = np.zeros(1), np.zeros((1, 1))
        self._z2, self._r2 = np.zeros(2), np.zeros((2, 2))
        self.reset()

    def reset(self) -> None:
        """Back to "no sync yet"."""
        self.synced = False
        self._t: float | None = None
        self._last_edge = 0.0  # unwrapped rad
        self._t_edge = 0.0
        self._last_raw = math.nan

    # -------------------------------------------------------------- helpers

    def _next_pitch(self, edge_rad: float) -> float:
        """Distance from the tooth at ``edge_rad`` to the next one (3 pitches across the gap)."""
        deg = math.degrees(edge_rad) % 360.0
        d = abs((deg - self.s.gap_last_tooth_deg + 180.0) % 360.0 - 180.0)
        return self._pitch * (self.s.missing_teeth + 1) if d < self.s.tooth_pitch_deg / 2 else self._pitch

    def _init(self, t_s: float, z_rad: float, speed_hint_rpm: float | None) -> None:
        w0 = 0.0 if speed_hint_rpm is None or not math.isfinite(speed_hint_rpm) else speed_hint_rpm * math.pi / 30.0
        self.kf.x = np.array([z_rad, w0, 0.0])
        self.kf.P = np.diag([self._pitch**2, self.s.initial_speed_std_rad_s**2, self.s.initial_accel_std_rad_s2**2])
        self._last_edge = z_rad
        self._t = t_s
        self._t_edge = t_s
        self.synced = True

    def _estimate(self, t_s: float) -> CrankEstimate:
        th, w, a = self.kf.x.tolist()
        return frozen.build(  # every field, in declaration order (tests/system/test_frozen_records.py)
            CrankEstimate,
            {
                "t_s": t_s,
                "synced": True,
                "theta_deg": math.degrees(th) % 720.0,
                "omega_rad_s": w,
                "alpha_rad_s2": a,
                "omega_std_rad_s": math.sqrt(max(float(self.kf.P[1, 1]), 0.0)),
            },
        )

    # -------------------------------------------------------------- the step

    def update(self, t_s: float, crank_angle_deg: float, speed_hint_rpm: float | None = None) -> CrankEstimate:
        """One measurement: tooth angle (0-720 deg, NaN before sync) at time ``t_s``.

        ``speed_hint_rpm`` is the bus engine-speed signal (the ECU's tooth-period
        speed).  It seeds the speed at sync, is returned as the speed while there
        is no sync, and - with ``fuse_bus_speed`` - is fused as a second
        measurement of omega with std ``speed_meas_std_rpm``.  ``None`` means
        angle only.
        """
        if not math.isfinite(crank_angle_deg):
            if self.synced:
                log.info("crank KF: sync lost at t=%.4f s", t_s)
            self.reset()
            w = 0.0 if speed_hint_rpm is None or not math.isfinite(speed_hint_rpm) else speed_hint_rpm * math.pi / 30.0
            return CrankEstimate(t_s, False, math.nan, w, 0.0, math.inf)
        z = math.radians(crank_angle_deg % 720.0)
        if not self.synced or self._t is None:
            self._init(t_s, z, speed_hint_rpm)
            self._last_raw = crank_angle_deg
            return self._estimate(t_s)
        dt = t_s - self._t
        if dt <= 0.0:
            return self._estimate(t_s)
        if dt > self.s.dt_max_s:
            log.info("crank KF: %.3f s without data, re-initialised", dt)
            self._init(t_s, z, speed_hint_rpm)
            self._last_raw = crank_angle_deg
            return self._estimate(t_s)
        self._t = t_s

        kf = self.kf
        if dt != self._dt_cached:  # the control period is fixed: build F and the unit Q once
            self._F = np.array([[1.0, dt, 0.5 * dt * dt], [0.0, 1.0, dt], [0.0, 0.0, 1.0]])
            self._Q_unit = _white_jerk_q(dt, 1.0)
            self._dt_cached = dt
        kf.F = self._F
        # Compression pulses are periodic in angle, so the jerk they cause grows
        # with speed: jerk PSD scales with |omega| (stationary in the angle domain).
        w_abs = max(abs(float(kf.x[1])), self.s.jerk_psd_speed_floor_rad_s)
        np.multiply(self._Q_unit, self.s.jerk_psd_rad2_per_s5 * w_abs / self.s.jerk_psd_reference_speed_rad_s, out=self._Q)
        kf.Q = self._Q
        kf.predict()
        th_pred = float(kf.x[0])
        z_u = z + _CYCLE * round((th_pred - z) / _CYCLE)  # 720 deg unwrap against the prediction

        z_angle = r_angle = None
        if crank_angle_deg != self._last_raw:
            # New edge during (t - dt, t]: angle now = edge + travel since the edge.
            w = max(float(kf.x[1]), 0.0)
            travel = min(w * dt, self._next_pitch(z_u))
            z_angle, r_angle = z_u + 0.5 * travel, travel**2 / 12.0 + self._floor_var
            self._last_edge = z_u
            self._last_raw = crank_angle_deg
            self._t_edge = t_s
        else:
            nxt = self._last_edge + self._next_pitch(self._last_edge)
            if th_pred > nxt:  # we would have seen the next tooth
                z_angle, r_angle = nxt, self._floor_var
            elif th_pred < self._last_edge:  # the wheel does not run backwards past an edge we saw
                z_angle, r_angle = self._last_edge, self._floor_var
            if t_s - self._t_edge > self.s.standstill_timeout_s:  # no tooth for that long: at rest
                if z_angle is not None:  # the angle first, then the rest projection, then the speed
                    kf.dim_z = 1
                    kf.update(np.array([z_angle]), R=np.array([[r_angle]]), H=_H_ANGLE)
                    z_angle = None
                kf.x[1] = 0.0
                kf.x[2] = 0.0
        z_speed = r_speed = None
        if self.s.fuse_bus_speed and speed_hint_rpm is not None and math.isfinite(speed_hint_rpm):
            sd = self.s.speed_meas_std_rpm * math.pi / 30.0
            z_speed, r_speed = speed_hint_rpm * math.pi / 30.0, sd * sd
        # (z and R in buffers refilled each step: filterpy reads R and keeps its own copy of z)
        if z_angle is not None and z_speed is not None:
            kf.dim_z = 2  # filterpy checks z against dim_z
            z2, r2 = self._z2, self._r2
            z2[0], z2[1], r2[0, 0], r2[1, 1] = z_angle, z_speed, r_angle, r_speed
            kf.update(z2, R=r2, H=_H_BOTH)
        elif z_angle is not None or z_speed is not None:
            kf.dim_z = 1
            z1, r1 = self._z1, self._r1
            z1[0], r1[0, 0] = (z_angle, r_angle) if z_angle is not None else (z_speed, r_speed)
            kf.update(z1, R=r1, H=_H_ANGLE if z_angle is not None else _H_SPEED)
        # The crank does not turn backwards under the starter or combustion:
        # project the state onto omega >= 0 (constrained KF by estimate projection).
        if kf.x[1] < 0.0:
            kf.x[1] = 0.0
            kf.x[2] = max(float(kf.x[2]), 0.0)
        return self._estimate(t_s)


# ===================================================================== SoC


def ocv_V(battery: BatteryModel, soc: float) -> float:
    """Open-circuit voltage from the OCV(SoC) table (linear, clamped at the ends; as numpy.interp)."""
    pts, ocv = battery.ocv_soc, battery.ocv_V
    if soc <= pts[0]:
        return float(ocv[0])
    if soc >= pts[-1]:
        return float(ocv[-1])
    if soc != soc:
        return math.nan
    i = bisect.bisect_right(pts, soc) - 1
    return ocv[i] + (ocv[i + 1] - ocv[i]) * (soc - pts[i]) / (pts[i + 1] - pts[i])


def soc_from_ocv(battery: BatteryModel, ocv: float) -> float:
    """The inverse of :func:`ocv_V` (the table is increasing), clamped to [0, 1]."""
    return float(np.interp(ocv, battery.ocv_V, battery.ocv_soc))


def docv_dsoc_V(battery: BatteryModel, soc: float) -> float:
    """Slope of the OCV table at ``soc`` (the segment's slope; end segments beyond the table)."""
    pts = battery.ocv_soc
    i = min(max(bisect.bisect_right(pts, soc) - 1, 0), len(pts) - 2)  # (np.clip on a scalar is far slower)
    return (battery.ocv_V[i + 1] - battery.ocv_V[i]) / (pts[i + 1] - pts[i])


@dataclass(frozen=True)
class SocEstimate:
    t_s: float
    soc: float
    soc_std: float
    polarisation_V: float
    innovation_V: float


class SocEstimator:
    """Extended Kalman filter on [SoC, polarisation voltage V1].

    Model (eq. (39)-(40) with one RC branch)::

        dSoC/dt = -I / (3600 Q)                  I discharge-positive [A], Q [Ah]
        dV1/dt  = -V1 / tau + I R1 / tau
        V       = OCV(SoC) - R0 I - V1

    The state transition is linear (exact discretisation with the current held
    over the interval: ``F = diag(1, a)``, ``a = exp(-dt / tau)``), the measurement
    is nonlinear through the OCV map, linearised at the prediction (``H = [dOCV/dSoC, -1]``).
    The filter is filterpy's ``KalmanFilter.predict`` / ``update`` (Joseph form) written out
    for these two states in plain floats - the same equations term by term, without the 2x2
    numpy arrays, copies and the ``deepcopy`` of z that made it a tenth of the control loop
    (docs/PERFORMANCE.md section 3).  ``tests/supervisor/test_ctrl_estimation.py`` checks it
    against filterpy's own filter on the same samples (equal to round-off, 1e-12 relative).
    """

    def __init__(self, battery: BatteryModel, settings: SocEstimatorSettings) -> None:
        self.b = battery
        self.s = settings
        self._x0, self._x1 = float(settings.initial_soc), 0.0  # SoC, V1 [V]
        # covariance P (symmetric, kept as its four entries as the filter computes them)
        self._p00, self._p01, self._p10, self._p11 = float(settings.initial_soc_std) ** 2, 0.0, 0.0, 0.05**2
        self._r = float(settings.voltage_noise_std_V) ** 2
        self._t: float | None = None
        self._i_last = 0.0
        self._dt_cached = math.nan
        self._a = self._b0 = self._b1 = self._q0 = self._q1 = 0.0
        self.initialised_from_ocv = False  # True once the first sample was a rested OCV (key-on)

    @property
    def x(self) -> tuple[float, float]:
        """The state [SoC, V1]."""
        return (self._x0, self._x1)

    @property
    def P(self) -> tuple[tuple[float, float], tuple[float, float]]:
        """The state covariance."""
        return ((self._p00, self._p01), (self._p10, self._p11))

    def _init_from_rest(self, current_A: float, voltage_V: float) -> bool:
        """Key-on: a first sample with the battery at rest (0 <= I <= rest_current_max_A: the key-on loads, no
        crank, no charge) reads the SoC from the rested OCV, ``V + R0 I`` back through the OCV map (eq. (39)),
        with ``rest_ocv_soc_std``; fused with the stored prior (inverse-variance weights).  True if it did."""
        if not (math.isfinite(current_A) and math.isfinite(voltage_V)) or not 0.0 <= current_A <= self.s.rest_current_max_A:
            return False
        soc_ocv = soc_from_ocv(self.b, voltage_V + self.b.internal_resistance_ohm * current_A)
        w_ocv, w_prior = 1.0 / self.s.rest_ocv_soc_std**2, 1.0 / self._p00
        self._x0, self._x1 = (w_ocv * soc_ocv + w_prior * self._x0) / (w_ocv + w_prior), 0.0
        self._p00 = 1.0 / (w_ocv + w_prior)
        self.initialised_from_ocv = True
        return True

    def _predict(self, u: float) -> None:
        """``x = F x + B u``, ``P = F P F' + Q`` with ``F = diag(1, a)``, ``Q = diag(q0, q1)``."""
        a = self._a
        self._x0 = self._x0 + self._b0 * u
        self._x1 = a * self._x1 + self._b1 * u
        p00, p01, p10, p11 = self._p00, self._p01, self._p10, self._p11
        self._p00 = p00 + self._q0
        self._p01 = p01 * a
        self._p10 = a * p10
        self._p11 = (a * p11) * a + self._q1

    def _update(self, y: float, h0: float) -> None:
        """Measurement update with innovation ``y`` and ``H = [h0, -1]`` (Joseph form, as filterpy)."""
        p00, p01, p10, p11, r = self._p00, self._p01, self._p10, self._p11, self._r
        pht0 = p00 * h0 - p01  # P H'
        pht1 = p10 * h0 - p11
        si = 1.0 / (h0 * pht0 - pht1 + r)  # S = H P H' + R
        k0, k1 = pht0 * si, pht1 * si  # K = P H' / S
        self._x0 = self._x0 + k0 * y
        self._x1 = self._x1 + k1 * y
        # P = (I - K H) P (I - K H)' + K R K'
        i00, i01, i10, i11 = 1.0 - k0 * h0, k0, -(k1 * h0), 1.0 + k1
        m00, m01 = i00 * p00 + i01 * p10, i00 * p01 + i01 * p11
        m10, m11 = i10 * p00 + i11 * p10, i10 * p01 + i11 * p11
        self._p00 = m00 * i00 + m01 * i01 + k0 * r * k0
        self._p01 = m00 * i10 + m01 * i11 + k0 * r * k1
        self._p10 = m10 * i00 + m11 * i01 + k1 * r * k0
        self._p11 = m10 * i10 + m11 * i11 + k1 * r * k1

    def update(self, t_s: float, current_A: float, voltage_V: float) -> SocEstimate:
        """One sample of battery current (discharge positive) and terminal voltage."""
        init = False
        if self._t is not None:
            dt = t_s - self._t
            if dt > 0.0:
                if dt != self._dt_cached:  # PLANT_ELEC comes at a fixed period: F, B, Q once
                    a = math.exp(-dt / self.b.polarisation_time_constant_s)
                    self._a = a
                    self._b0 = -dt / (3600.0 * self.b.capacity_Ah)
                    self._b1 = self.b.polarisation_resistance_ohm * (1.0 - a)
                    self._q0 = self.s.soc_process_std_per_sqrt_s**2 * dt
                    self._q1 = self.s.polarisation_process_std_V_per_sqrt_s**2 * dt
                    self._dt_cached = dt
                self._predict(self._i_last)
                self._t = t_s
        else:
            self._t = t_s
            init = self._init_from_rest(current_A, voltage_V)  # that sample is then used (not twice)
        self._i_last = current_A
        innov = 0.0
        charging_hard = current_A < -self.s.voltage_update_charge_max_A  # discharge positive
        cranking = current_A > self.s.voltage_update_discharge_max_A
        if math.isfinite(voltage_V) and math.isfinite(current_A) and not charging_hard and not cranking and not init:
            x0 = self._x0
            innov = voltage_V - (ocv_V(self.b, x0) - self.b.internal_resistance_ohm * current_A - self._x1)
            self._update(innov, docv_dsoc_V(self.b, x0))
        self._x0 = min(max(self._x0, 0.0), 1.0)
        return frozen.build(  # every field in order (tests/system/test_frozen_records.py)
            SocEstimate,
            {"t_s": t_s, "soc": self._x0, "soc_std": math.sqrt(self._p00), "polarisation_V": self._x1, "innovation_V": innov},
        )
