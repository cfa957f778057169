"""CrankKalman (60-2 tooth angle -> theta, omega, alpha) and SocEstimator (EKF with the OCV map)."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from supervisor.estimation import CrankKalman, SocEstimator, docv_dsoc_V, ocv_V
from supervisor.params import load_controller_params

P = load_controller_params()


def _noisy_60_2(seed: int = 7, dt: float = 1e-3, t_end: float = 2.0, t_sync: float = 0.05):
    """A crank from rest to 850 rpm with 2-per-rev compression ripple, seen through a 60-2 wheel.

    Noise: per-tooth spacing error (0.1 deg std) and edge timing jitter (50 us std);
    the ECU reports the nominal angle of the last tooth passed (cylinder-1 frame,
    0-720 deg), NaN before sync.
    """
    rng = np.random.default_rng(seed)
    kf = P.crank_kf
    t = np.arange(0.0, t_end, dt)
    s = np.clip(t / 1.0, 0.0, 1.0)
    w_mean = 89.0 * (10 * s**3 - 15 * s**4 + 6 * s**5)
    w = np.empty_like(t)
    theta = np.empty_like(t)
    th = 0.0
    for k in range(len(t)):
        w[k] = w_mean[k] + 6.0 * math.sin(2.0 * th) * min(1.0, t[k] / 0.2)
        th += w[k] * dt
        theta[k] = th
    pitch = kf.tooth_pitch_deg
    n_pos = int(round(360.0 / pitch))
    nominal = (kf.gap_last_tooth_deg + (kf.missing_teeth + 1) * pitch + pitch * np.arange(n_pos)) % 360.0
    present = np.sort(nominal[: n_pos - kf.missing_teeth])
    err = rng.normal(0.0, 0.1, present.size)
    true_edges = present + err

    def last_tooth(d: float) -> float:
        rev, a = divmod(d, 360.0)
        i = np.searchsorted(true_edges, a, side="right") - 1
        if i < 0:
            return (rev - 1) * 360.0 + present[-1]
        return rev * 360.0 + present[i]

    deg = np.degrees(theta) + np.degrees(w) * rng.normal(0.0, 5e-5, t.size)
    meas = np.array([last_tooth(d) for d in deg]) % 720.0
    meas[t < t_sync] = np.nan
    return t, w, meas


def _rms(x: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.square(x))))


def test_kalman_speed_beats_raw_differentiation_on_noisy_60_2() -> None:
    t, w_true, meas = _noisy_60_2()
    kf = CrankKalman(P.crank_kf)
    est = np.array([kf.update(float(tk), float(m), None).omega_rad_s for tk, m in zip(t, meas)])
    valid = np.isfinite(meas)
    unwrapped = np.unwrap(np.radians(np.where(valid, meas, 0.0)), period=4 * np.pi)
    raw = np.full_like(t, np.nan)
    raw[1:] = np.diff(unwrapped) / np.diff(t)
    m = valid.copy()
    m[1:] &= valid[:-1]
    m &= t > 0.1
    kf_rms, raw_rms = _rms(est[m] - w_true[m]), _rms(raw[m] - w_true[m])
    assert kf_rms < 0.3 * raw_rms, (kf_rms, raw_rms)
    assert kf_rms < 8.0  # rad/s: mean speed tracked, ripple partly (1 kHz samples of 6 deg teeth)
    # and the KF is not just a heavy low-pass: its mean error is small
    assert abs(float(np.mean(est[m] - w_true[m]))) < 2.0


def test_kalman_angle_handles_wrap_and_gap() -> None:
    t, w_true, meas = _noisy_60_2()
    kf = CrankKalman(P.crank_kf)
    th_true = np.degrees(np.cumsum(w_true) * 1e-3)
    errs = []
    for k, (tk, m) in enumerate(zip(t, meas)):
        e = kf.update(float(tk), float(m), None)
        if e.synced and tk > 0.2:
            d = (e.theta_deg - (th_true[k] % 720.0) + 360.0) % 720.0 - 360.0
            errs.append(d)
    errs = np.array(errs)
    assert np.max(np.abs(errs)) < 8.0  # never a wrap (720) or gap (18 deg) jump; within ~1 pitch
    assert _rms(errs) < 3.0


def test_no_sync_yet_and_sync_loss() -> None:
    kf = CrankKalman(P.crank_kf)
    e = kf.update(0.0, math.nan, 120.0)
    assert not e.synced and math.isnan(e.theta_deg)
    assert e.omega_rad_s == pytest.approx(120.0 * math.pi / 30.0)
    e = kf.update(0.001, 100.0, 120.0)
    assert e.synced and e.theta_deg == pytest.approx(100.0)
    assert e.omega_rad_s == pytest.approx(120.0 * math.pi / 30.0)  # seeded from the bus speed
    e = kf.update(0.002, math.nan, 0.0)
    assert not e.synced and not kf.synced


def test_speed_decays_to_zero_when_teeth_stop() -> None:
    kf = CrankKalman(P.crank_kf)
    t, ang = 0.0, 0.0
    for _ in range(300):  # 50 rad/s for 0.3 s
        t += 1e-3
        ang += math.degrees(50.0 * 1e-3)
        kf.update(t, (ang - ang % 6.0) % 720.0 if (ang % 360.0) < 258.0 or (ang % 360.0) >= 276.0 else 258.0, None)
    last = (ang - ang % 6.0) % 720.0
    e = None
    for _ in range(150):  # engine stops dead: no new edge
        t += 1e-3
        e = kf.update(t, last, None)
    assert e is not None and abs(e.omega_rad_s) < 5.0


def test_ocv_map_and_slope() -> None:
    b = P.battery
    assert ocv_V(b, 1.0) == pytest.approx(b.ocv_V[-1])
    assert ocv_V(b, 0.5) == pytest.approx(b.ocv_V[2])
    assert docv_dsoc_V(b, 0.1) == pytest.approx((b.ocv_V[1] - b.ocv_V[0]) / (b.ocv_soc[1] - b.ocv_soc[0]))


def _battery_truth(soc0: float, currents: np.ndarray, dt: float, seed: int = 3):
    """Truth: the eq. (39)-(40) battery (no RC branch, as the plant) with voltage noise."""
    b = P.battery
    rng = np.random.default_rng(seed)
    soc = soc0
    socs, volts = [], []
    for i in currents:
        soc -= i * dt / (3600.0 * b.capacity_Ah)
        socs.append(soc)
        volts.append(ocv_V(b, soc) - b.internal_resistance_ohm * i + rng.normal(0.0, 0.02))
    return np.array(socs), np.array(volts)


def test_soc_estimator_converges_from_a_wrong_prior() -> None:
    dt = 0.1
    n = 3000  # 300 s
    rng = np.random.default_rng(11)
    # alternating discharge/charge pulses like stop-start with accessories
    currents = np.where((np.arange(n) // 100) % 2 == 0, 40.0, -30.0) + rng.normal(0, 2.0, n)
    soc_true, v = _battery_truth(0.55, currents, dt)
    est = SocEstimator(P.battery, dataclasses.replace(P.soc_estimator, initial_soc=0.9))
    out = [est.update(k * dt, float(i), float(vv)) for k, (i, vv) in enumerate(zip(currents, v))]
    final = out[-1]
    assert abs(final.soc - soc_true[-1]) < 0.03
    assert final.soc_std < P.soc_estimator.initial_soc_std


def test_soc_estimator_tracks_a_start_pulse_without_jumping() -> None:
    """A 600 A, 1.5 s crank pulls the voltage down ~2.7 V: the estimate must not read that as empty."""
    dt = 0.002
    currents = np.concatenate([np.zeros(500), np.full(750, 600.0), np.full(2000, -40.0)])
    soc_true, v = _battery_truth(0.7, currents, dt)
    est = SocEstimator(P.battery, dataclasses.replace(P.soc_estimator, initial_soc=0.7, initial_soc_std=0.02))
    socs = np.array([est.update(k * dt, float(i), float(vv)).soc for k, (i, vv) in enumerate(zip(currents, v))])
    assert np.max(np.abs(socs - soc_true)) < 0.03


def test_soc_estimate_not_pulled_up_by_charge_polarisation() -> None:
    """At rest the OCV corrects the prior; while the alternator charges hard the terminal voltage
    (~13.9 V, charge polarisation) must not be read as OCV - coulomb counting only."""
    p = load_controller_params()
    est = SocEstimator(p.battery, p.soc_estimator)
    true = 0.52
    ocv = float(np.interp(true, p.battery.ocv_soc, p.battery.ocv_V))
    t = 0.0
    for _ in range(500):  # 5 s at rest, 10 ms samples
        t += 0.01
        e = est.update(t, 0.0, ocv)
    assert abs(e.soc - true) < 0.05
    soc = e.soc
    i_charge = -45.0  # A, discharge positive
    for _ in range(6000):  # 60 s charging at 13.9 V
        t += 0.01
        e = est.update(t, i_charge, 13.9)
    expected = soc - i_charge * 60.0 / (3600.0 * p.battery.capacity_Ah)
    assert e.soc == pytest.approx(expected, abs=0.01)
    assert e.soc < 0.6


def _filterpy_soc_reference(settings, samples):
    """The SoC EKF as it ran on filterpy's KalmanFilter before it was written out in floats
    (a486f7f): the reference the plain-float filter must equal to round-off."""
    from supervisor.estimation import KalmanFilter, _inv_small, soc_from_ocv

    b, s = P.battery, settings
    ekf = KalmanFilter(dim_x=2, dim_z=1, dim_u=1)
    ekf.inv = _inv_small
    ekf.x = np.array([s.initial_soc, 0.0])
    ekf.P = np.diag([s.initial_soc_std**2, 0.05**2])
    ekf.R = np.array([[s.voltage_noise_std_V**2]])
    t_prev, i_last, out = None, 0.0, []
    for t, i, v in samples:
        init = False
        if t_prev is not None:
            dt = t - t_prev
            if dt > 0.0:
                a = math.exp(-dt / b.polarisation_time_constant_s)
                ekf.F = np.array([[1.0, 0.0], [0.0, a]])
                ekf.B = np.array([[-dt / (3600.0 * b.capacity_Ah)], [b.polarisation_resistance_ohm * (1.0 - a)]])
                ekf.Q = np.array([[s.soc_process_std_per_sqrt_s**2 * dt, 0.0], [0.0, s.polarisation_process_std_V_per_sqrt_s**2 * dt]])
                ekf.predict(u=np.array([i_last]))
                t_prev = t
        else:
            t_prev = t
            if math.isfinite(i) and math.isfinite(v) and 0.0 <= i <= s.rest_current_max_A:
                soc_ocv = soc_from_ocv(b, v + b.internal_resistance_ohm * i)
                w_ocv, w_prior = 1.0 / s.rest_ocv_soc_std**2, 1.0 / float(ekf.P[0, 0])
                ekf.x = np.array([(w_ocv * soc_ocv + w_prior * float(ekf.x[0])) / (w_ocv + w_prior), 0.0])
                ekf.P[0, 0] = 1.0 / (w_ocv + w_prior)
                init = True
        i_last = i
        if math.isfinite(v) and math.isfinite(i) and not i < -s.voltage_update_charge_max_A and not i > s.voltage_update_discharge_max_A and not init:
            h = np.array([[docv_dsoc_V(b, float(ekf.x[0])), -1.0]])
            innov = v - (ocv_V(b, float(ekf.x[0])) - b.internal_resistance_ohm * i - float(ekf.x[1]))
            ekf.update(np.array([innov + float(h[0, 0] * ekf.x[0] + h[0, 1] * ekf.x[1])]), H=h)
        ekf.x[0] = min(max(float(ekf.x[0]), 0.0), 1.0)
        out.append((float(ekf.x[0]), math.sqrt(float(ekf.P[0, 0])), float(ekf.x[1])))
    return out


@pytest.mark.parametrize("rest_start", [True, False])
def test_soc_estimator_equals_filterpys_filter_to_round_off(rest_start: bool) -> None:
    """The plain-float EKF is filterpy's predict/update term by term: the same estimates to
    round-off (1e-12 relative) over cranks, charging, rest, a NaN voltage and an irregular period."""
    rng = np.random.default_rng(5)
    dt = 0.01
    currents = np.concatenate([np.full(50, 2.0 if rest_start else -20.0), np.full(150, 600.0), np.full(3000, -60.0), np.full(2000, 8.0)])
    currents = currents + rng.normal(0.0, 1.0, currents.size)
    _, volts = _battery_truth(0.62, currents, dt)
    volts[700] = math.nan
    times = np.cumsum(np.where(np.arange(currents.size) % 97 == 0, 2 * dt, dt))
    samples = [(float(t), float(i), float(v)) for t, i, v in zip(times, currents, volts)]
    settings = dataclasses.replace(P.soc_estimator, initial_soc=0.75)
    est = SocEstimator(P.battery, settings)
    got = [est.update(t, i, v) for t, i, v in samples]
    assert est.initialised_from_ocv is rest_start
    ref = _filterpy_soc_reference(settings, samples)
    assert [g.soc for g in got] == pytest.approx([r[0] for r in ref], rel=1e-12, abs=1e-15)
    assert [g.soc_std for g in got] == pytest.approx([r[1] for r in ref], rel=1e-12, abs=1e-15)
    assert [g.polarisation_V for g in got] == pytest.approx([r[2] for r in ref], rel=1e-12, abs=1e-15)
    exact = sum(g.soc == r[0] for g, r in zip(got, ref))
    print(f"{exact} of {len(ref)} SoC estimates bit-identical to filterpy's")
