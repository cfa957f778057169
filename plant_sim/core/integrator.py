"""Fixed-step explicit Runge-Kutta integrator of the crank-angle model.

Each control period is split into equal sub-steps no larger than
``integrator.max_step_deg`` of crank angle and ``integrator.max_step_s``; the
modes change only between sub-steps (:func:`plant_sim.core.events.handle_events`),
and a sub-step that crosses an EVO or start of injection is redone in two parts
split at it.  The Plant calls :func:`advance_packed` once per control period on
one work array and one packed parameter array (:mod:`plant_sim.core.layout`), so
the call has four arguments and allocates nothing.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from plant_sim.core.events import angle_event_fraction, check_breakaway, handle_events
from plant_sim.core.layout import (
    A_NSUB, A_PINION, A_STUCK, A_T, C_BURN, C_CLOSED, C_PMAX, NOISE_ROWS, N_FIXED, N_NOISE, P_HDEG, P_HMAX,
    P_METHOD, P_SPDTO, U_INJ, U_MODE, U_SOLENOID, X_I_S, X_OMEGA, X_P0, X_SOC, X_THETA, scratch_size,
    unpack_params, work_layout
)
from plant_sim.core.rhs import rest_kinematics, rhs_rest, rhs_sc
from plant_sim.drivetrain import PINION_OUT
from plant_sim.core.sensor import sensor_vector_into



@njit(cache=True, error_model="numpy", _nrt=False)
def sincos_shifted(a: float, s_a: float, c_a: float, b: float) -> tuple[float, float]:
    """sin b and cos b from s_a = sin a, c_a = cos a for b near a (the RK stages of one sub-step).

    Angle addition with the series of sin and cos of the shift d = b - a (exact in
    floating point for a, b of the same sign and size); truncation below 1e-18 for
    |d| <= 0.1 rad, a larger shift is applied in pieces of at most 0.1 rad (about one
    ulp each). No libm call: LLVM treats sin/cos as pure and hoisted a direct fallback
    call out of its branch into every evaluation.
    """
    d = b - a
    if abs(d) > 0.1:
        return _sincos_shifted_pieces(s_a, c_a, d)
    sd, cd = _sincos_series(d)
    return s_a * cd + c_a * sd, c_a * cd - s_a * sd


@njit(cache=True, error_model="numpy", _nrt=False)
def _sincos_series(d: float) -> tuple[float, float]:
    """sin d and cos d by their series, for |d| <= 0.1 rad (truncation below 1e-18)."""
    d2 = d * d
    sd = d * (1.0 - d2 * (1.0 / 6.0) * (1.0 - d2 * (1.0 / 20.0) * (1.0 - d2 * (1.0 / 42.0) * (1.0 - d2 * (1.0 / 72.0)))))
    cd = 1.0 - d2 * 0.5 * (1.0 - d2 * (1.0 / 12.0) * (1.0 - d2 * (1.0 / 30.0) * (1.0 - d2 * (1.0 / 56.0) * (1.0 - d2 * (1.0 / 90.0)))))
    return sd, cd


@njit(cache=True, error_model="numpy", _nrt=False)
def _sincos_shifted_pieces(s: float, c: float, d: float) -> tuple[float, float]:
    """:func:`sincos_shifted` for |d| > 0.1: the shift in m equal pieces of at most 0.1 rad."""
    m = int(abs(d) * 10.0) + 1
    sd, cd = _sincos_series(d / m)
    for _ in range(m):
        s, c = s * cd + c * sd, c * cd - s * sd
    return s, c



SC_ANCHOR = 64  # sub-steps between direct evaluations of sin and cos of the crank angle


@njit(cache=True, error_model="numpy", _nrt=False)
def _anchor_sincos(theta: float, sc: np.ndarray) -> None:
    """sin, cos and the angle into ``sc`` (see :func:`_rhs_at`)."""
    sc[0] = math.sin(theta)
    sc[1] = math.cos(theta)
    sc[2] = theta


@njit(cache=True, error_model="numpy", _nrt=False)
def _rhs_at(
    x: np.ndarray,
    u: np.ndarray,
    p: np.ndarray,
    offs: np.ndarray,
    ocv_x: np.ndarray,
    ocv_y: np.ndarray,
    eff_x: np.ndarray,
    eff_y: np.ndarray,
    aux: np.ndarray,
    cyl: np.ndarray,
    dx: np.ndarray,
    out: np.ndarray,
    sc: np.ndarray,
) -> None:
    """:func:`plant_sim.core.rhs.rhs` at a sub-step start, keeping sin and cos of its crank angle in ``sc`` for the stages.

    ``sc`` = (sin, cos, angle) of the previous start: the new ones follow by
    :func:`sincos_shifted` (the sub-step is small); :func:`_advance` sets them directly
    once per control period and every SC_ANCHOR sub-steps, so rounding cannot accumulate.
    """
    theta = x[X_THETA]
    if sc[2] != theta:
        sc[0], sc[1] = sincos_shifted(sc[2], sc[0], sc[1], theta)
        sc[2] = theta
    rhs_sc(x, u, p, offs, ocv_x, ocv_y, eff_x, eff_y, aux, cyl, dx, out, sc[0], sc[1])


@njit(cache=True, error_model="numpy", _nrt=False)
def _rk_step(
    x: np.ndarray,
    u: np.ndarray,
    p: np.ndarray,
    offs: np.ndarray,
    ocv_x: np.ndarray,
    ocv_y: np.ndarray,
    eff_x: np.ndarray,
    eff_y: np.ndarray,
    aux: np.ndarray,
    cyl: np.ndarray,
    out: np.ndarray,
    h: float,
    order: int,
    k1: np.ndarray,
    k2: np.ndarray,
    k3: np.ndarray,
    k4: np.ndarray,
    xt: np.ndarray,
    sc: np.ndarray,
) -> None:
    """One explicit Runge-Kutta step of size h from x with k1 = f(x) given (in place).

    ``sc`` holds sin and cos of ``x[X_THETA]`` (from :func:`_rhs_at`); the stages get theirs
    from :func:`sincos_shifted`.
    """
    n = x.shape[0]
    a = x[X_THETA]
    s_a = sc[0]
    c_a = sc[1]
    if order == 4:  # classical RK4
        for i in range(n):
            xt[i] = x[i] + 0.5 * h * k1[i]
        s_t, c_t = sincos_shifted(a, s_a, c_a, xt[X_THETA])
        rhs_sc(xt, u, p, offs, ocv_x, ocv_y, eff_x, eff_y, aux, cyl, k2, out, s_t, c_t)
        for i in range(n):
            xt[i] = x[i] + 0.5 * h * k2[i]
        s_t, c_t = sincos_shifted(a, s_a, c_a, xt[X_THETA])
        rhs_sc(xt, u, p, offs, ocv_x, ocv_y, eff_x, eff_y, aux, cyl, k3, out, s_t, c_t)
        for i in range(n):
            xt[i] = x[i] + h * k3[i]
        s_t, c_t = sincos_shifted(a, s_a, c_a, xt[X_THETA])
        rhs_sc(xt, u, p, offs, ocv_x, ocv_y, eff_x, eff_y, aux, cyl, k4, out, s_t, c_t)
        for i in range(n):
            x[i] = x[i] + h / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i])
    elif order == 3:  # Kutta's third order
        for i in range(n):
            xt[i] = x[i] + 0.5 * h * k1[i]
        s_t, c_t = sincos_shifted(a, s_a, c_a, xt[X_THETA])
        rhs_sc(xt, u, p, offs, ocv_x, ocv_y, eff_x, eff_y, aux, cyl, k2, out, s_t, c_t)
        for i in range(n):
            xt[i] = x[i] - h * k1[i] + 2.0 * h * k2[i]
        s_t, c_t = sincos_shifted(a, s_a, c_a, xt[X_THETA])
        rhs_sc(xt, u, p, offs, ocv_x, ocv_y, eff_x, eff_y, aux, cyl, k3, out, s_t, c_t)
        for i in range(n):
            x[i] = x[i] + h / 6.0 * (k1[i] + 4.0 * k2[i] + k3[i])
    else:  # Heun
        for i in range(n):
            xt[i] = x[i] + h * k1[i]
        s_t, c_t = sincos_shifted(a, s_a, c_a, xt[X_THETA])
        rhs_sc(xt, u, p, offs, ocv_x, ocv_y, eff_x, eff_y, aux, cyl, k2, out, s_t, c_t)
        for i in range(n):
            x[i] = x[i] + 0.5 * h * (k1[i] + k2[i])


@njit(cache=True, error_model="numpy")
def advance(
    x: np.ndarray,
    u: np.ndarray,
    p: np.ndarray,
    offs: np.ndarray,
    ocv_x: np.ndarray,
    ocv_y: np.ndarray,
    eff_x: np.ndarray,
    eff_y: np.ndarray,
    aux: np.ndarray,
    cyl: np.ndarray,
    out: np.ndarray,
    dt: float,
) -> None:
    """Advance the crank-angle model by ``dt`` with equal explicit Runge-Kutta sub-steps (in place)."""
    _advance(x, u, p, offs, ocv_x, ocv_y, eff_x, eff_y, aux, cyl, out, dt, np.empty(scratch_size(offs.shape[0])))


@njit(cache=True, error_model="numpy", _nrt=False)
def _advance(
    x: np.ndarray,
    u: np.ndarray,
    p: np.ndarray,
    offs: np.ndarray,
    ocv_x: np.ndarray,
    ocv_y: np.ndarray,
    eff_x: np.ndarray,
    eff_y: np.ndarray,
    aux: np.ndarray,
    cyl: np.ndarray,
    out: np.ndarray,
    dt: float,
    scratch: np.ndarray,
    rest_path: bool = True,
) -> None:
    """:func:`advance` with the stage vectors in ``scratch`` (:func:`plant_sim.core.layout.scratch_size`;
    no allocation per period).

    At rest (:func:`_at_rest`: the engine stuck, no pinion, no burn) the crank angle and speed
    cannot change within the period unless the engine breaks away, so the sub-steps take
    :func:`_rest_substep`: the same sub-steps and the same floats with the crank kinematics
    computed once per period instead of in every evaluation, and none of the angle events
    that cannot occur (tests/plant_sim/core: bit-identical to the general sub-step, which
    ``rest_path=False`` forces).
    """
    n = x.shape[0]
    ncyl = offs.shape[0]
    k1 = scratch[:n]
    k2 = scratch[n : 2 * n]
    k3 = scratch[2 * n : 3 * n]
    k4 = scratch[3 * n : 4 * n]
    xt = scratch[4 * n : 5 * n]
    x_old = scratch[5 * n : 6 * n]
    sc = scratch[6 * n : 6 * n + 3]  # sin, cos of the crank angle at the sub-step start, that angle
    kin = scratch[6 * n + 3 : 6 * n + 5 + 2 * ncyl]  # the crank kinematics at rest (rhs.rest_kinematics)
    _anchor_sincos(x[X_THETA], sc)  # directly once per period (see _rhs_at)
    rest = rest_path and _at_rest(x, u, aux, cyl)
    if rest:
        _flush_subnormal(x)
    # sub-step count: angle limit at the fastest plausible speed of this period, and the time limit
    _rhs_at(x, u, p, offs, ocv_x, ocv_y, eff_x, eff_y, aux, cyl, k1, out, sc)
    w_est = abs(x[X_OMEGA]) + abs(k1[X_OMEGA]) * dt
    nsub = int(math.ceil(max(w_est * dt / p[P_HDEG], dt / p[P_HMAX]) - 1e-9))
    if nsub < 1:
        nsub = 1
    h = dt / nsub
    # k1 of the first sub-step is the evaluation above; afterwards the evaluation at the end
    # of a sub-step (needed for the events) is the next k1, unless an event changed the modes,
    # so a sub-step costs (stages) evaluations: RK4 4, Kutta RK3 3, Heun RK2 2
    order = int(p[P_METHOD])
    if rest:  # sc holds sin and cos of the (constant) angle, as every evaluation of the period sees them
        rest_kinematics(x, p, offs, cyl, sc[0], sc[1], kin)
    k = 0
    while k < nsub:
        if k > 0:  # long periods: sin and cos directly again every SC_ANCHOR sub-steps
            _anchor_sincos(x[X_THETA], sc)
        for _ in range(min(SC_ANCHOR, nsub - k)):
            if check_breakaway(x, aux, out):
                _rhs_at(x, u, p, offs, ocv_x, ocv_y, eff_x, eff_y, aux, cyl, k1, out, sc)
                rest = False  # the crank moves from here on: the general sub-step
            if rest:
                _rest_substep(x, u, p, offs, ocv_x, ocv_y, eff_x, eff_y, aux, cyl, out, h, order, k1, k2, k3, k4, xt, kin)
                continue
            for i in range(n):
                x_old[i] = x[i]
            _rk_step(x, u, p, offs, ocv_x, ocv_y, eff_x, eff_y, aux, cyl, out, h, order, k1, k2, k3, k4, xt, sc)
            # an angle event (EVO, SOI) inside the sub-step: redo it in two parts split at the
            # event (its fraction from linear interpolation of the angle), so that the valve opens
            # or the fuel is latched at the event angle, not up to one sub-step late
            f = angle_event_fraction(x_old[X_THETA], x[X_THETA], p, offs, u[U_INJ] > 0.5)
            if f < 1.0 - 1e-6:
                for i in range(n):
                    x[i] = x_old[i]
                _rhs_at(x, u, p, offs, ocv_x, ocv_y, eff_x, eff_y, aux, cyl, k1, out, sc)
                h1 = max(f, 1e-6) * h
                _rk_step(x, u, p, offs, ocv_x, ocv_y, eff_x, eff_y, aux, cyl, out, h1, order, k1, k2, k3, k4, xt, sc)
                aux[A_T] += h1
                _rhs_at(x, u, p, offs, ocv_x, ocv_y, eff_x, eff_y, aux, cyl, k1, out, sc)
                handle_events(x_old, x, u, p, offs, aux, cyl, out, h1)
                for i in range(n):
                    x_old[i] = x[i]
                _rhs_at(x, u, p, offs, ocv_x, ocv_y, eff_x, eff_y, aux, cyl, k1, out, sc)
                h2 = h - h1
                _rk_step(x, u, p, offs, ocv_x, ocv_y, eff_x, eff_y, aux, cyl, out, h2, order, k1, k2, k3, k4, xt, sc)
                aux[A_T] += h2
                _rhs_at(x, u, p, offs, ocv_x, ocv_y, eff_x, eff_y, aux, cyl, k1, out, sc)
                if handle_events(x_old, x, u, p, offs, aux, cyl, out, h2):
                    _rhs_at(x, u, p, offs, ocv_x, ocv_y, eff_x, eff_y, aux, cyl, k1, out, sc)
                continue
            aux[A_T] += h
            _rhs_at(x, u, p, offs, ocv_x, ocv_y, eff_x, eff_y, aux, cyl, k1, out, sc)
            if handle_events(x_old, x, u, p, offs, aux, cyl, out, h):
                _rhs_at(x, u, p, offs, ocv_x, ocv_y, eff_x, eff_y, aux, cyl, k1, out, sc)
        k += SC_ANCHOR
    aux[A_NSUB] = nsub


@njit(cache=True, error_model="numpy", _nrt=False)
def _at_rest(x: np.ndarray, u: np.ndarray, aux: np.ndarray, cyl: np.ndarray) -> bool:
    """True when the crank angle and speed stay as they are for the whole period unless the
    engine breaks away: stuck at zero speed, solenoid off, pinion out, no cylinder burning.

    Then the angle rate (0 when stuck) and the speed rate (0 when stuck) are exactly zero in
    every stage, no valve, injection or tooth event can be crossed, the pinion cannot mesh,
    and only :func:`check_breakaway` can end it."""
    if aux[A_STUCK] < 0.5 or x[X_OMEGA] != 0.0 or u[U_SOLENOID] > 0.5 or aux[A_PINION] != PINION_OUT:
        return False
    for c in range(cyl.shape[0]):
        if cyl[c, C_BURN] > 0.5:
            return False
    return True


@njit(cache=True, error_model="numpy", _nrt=False)
def _flush_subnormal(x: np.ndarray) -> None:
    """State values below the smallest normal float (|v| < 2.2e-308) set to 0.

    At rest the belt and alternator oscillation (and the ESS motor's torque lag) decay
    exponentially until they sit at a subnormal fixed point (e.g. 1e-319 rad/s, where
    x + h dx rounds back to x), and arithmetic on subnormals costs the CPU ~100 cycles an
    operation: it had tripled the cost of every resting sub-step. Such a value is absorbed by
    every sum it enters, so no recorded figure changes; the state then rests at exact zeros.
    """
    for i in range(x.shape[0]):
        v = x[i]
        if v != 0.0 and abs(v) < 2.2250738585072014e-308:
            x[i] = 0.0


@njit(cache=True, error_model="numpy", _nrt=False)
def _rest_events(x: np.ndarray, u: np.ndarray, cyl: np.ndarray) -> bool:
    """What :func:`plant_sim.core.events.handle_events` does under :func:`_at_rest` (no angle
    crossed, pinion out, engine stuck): the cycle's peak pressure, the open main contact, the
    SoC clip; True when a state changed."""
    changed = False
    for c in range(cyl.shape[0]):
        if cyl[c, C_CLOSED] > 0.5 and x[X_P0 + c] > cyl[c, C_PMAX]:
            cyl[c, C_PMAX] = x[X_P0 + c]
    if u[U_MODE] < 0.5 and x[X_I_S] != 0.0:
        x[X_I_S] = 0.0  # main contact open
        changed = True
    if x[X_SOC] > 1.0:
        x[X_SOC] = 1.0
    return changed


@njit(cache=True, error_model="numpy", _nrt=False)
def _rest_substep(
    x: np.ndarray,
    u: np.ndarray,
    p: np.ndarray,
    offs: np.ndarray,
    ocv_x: np.ndarray,
    ocv_y: np.ndarray,
    eff_x: np.ndarray,
    eff_y: np.ndarray,
    aux: np.ndarray,
    cyl: np.ndarray,
    out: np.ndarray,
    h: float,
    order: int,
    k1: np.ndarray,
    k2: np.ndarray,
    k3: np.ndarray,
    k4: np.ndarray,
    xt: np.ndarray,
    kin: np.ndarray,
) -> None:
    """One sub-step of :func:`_advance` under :func:`_at_rest`: :func:`_rk_step` with
    :func:`plant_sim.core.rhs.rhs_rest` (the same stage arithmetic), the end evaluation as the
    next k1, :func:`_rest_events`. No angle event can split it (the angle does not move)."""
    n = x.shape[0]
    if order == 4:
        for i in range(n):
            xt[i] = x[i] + 0.5 * h * k1[i]
        rhs_rest(xt, u, p, offs, ocv_x, ocv_y, eff_x, eff_y, aux, cyl, k2, out, kin)
        for i in range(n):
            xt[i] = x[i] + 0.5 * h * k2[i]
        rhs_rest(xt, u, p, offs, ocv_x, ocv_y, eff_x, eff_y, aux, cyl, k3, out, kin)
        for i in range(n):
            xt[i] = x[i] + h * k3[i]
        rhs_rest(xt, u, p, offs, ocv_x, ocv_y, eff_x, eff_y, aux, cyl, k4, out, kin)
        for i in range(n):
            x[i] = x[i] + h / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i])
    elif order == 3:
        for i in range(n):
            xt[i] = x[i] + 0.5 * h * k1[i]
        rhs_rest(xt, u, p, offs, ocv_x, ocv_y, eff_x, eff_y, aux, cyl, k2, out, kin)
        for i in range(n):
            xt[i] = x[i] - h * k1[i] + 2.0 * h * k2[i]
        rhs_rest(xt, u, p, offs, ocv_x, ocv_y, eff_x, eff_y, aux, cyl, k3, out, kin)
        for i in range(n):
            x[i] = x[i] + h / 6.0 * (k1[i] + 4.0 * k2[i] + k3[i])
    else:
        for i in range(n):
            xt[i] = x[i] + h * k1[i]
        rhs_rest(xt, u, p, offs, ocv_x, ocv_y, eff_x, eff_y, aux, cyl, k2, out, kin)
        for i in range(n):
            x[i] = x[i] + 0.5 * h * (k1[i] + k2[i])
    aux[A_T] += h
    rhs_rest(x, u, p, offs, ocv_x, ocv_y, eff_x, eff_y, aux, cyl, k1, out, kin)
    if _rest_events(x, u, cyl):
        rhs_rest(x, u, p, offs, ocv_x, ocv_y, eff_x, eff_y, aux, cyl, k1, out, kin)



@njit(cache=True, error_model="numpy")
def advance_packed(w: np.ndarray, packed: np.ndarray, cyl: np.ndarray, dt: float, rest_path: bool = True) -> None:
    """One control period on the packed arrays (work array ``w``, see :func:`plant_sim.core.layout.work_layout`).

    :func:`advance`, then the sensors with the next row of the noise block (its index
    in ``w`` is advanced here) into the sensor slots of ``w``: one compiled call of
    four arguments per period, nothing allocated. ``rest_path=False`` takes the general
    sub-step at rest too (the reference of the tests).
    """
    ncyl = cyl.shape[0]
    nx = N_FIXED + 2 * ncyl  # layout.n_state
    o_u, o_aux, o_out, o_sens, o_ni, o_noise, o_scr, o_end = work_layout(ncyl)
    x = w[:nx]
    u = w[o_u:o_aux]
    aux = w[o_aux:o_out]
    out = w[o_out:o_sens]
    p, offs, ocv_x, ocv_y, eff_x, eff_y = unpack_params(packed, ncyl)
    _advance(x, u, p, offs, ocv_x, ocv_y, eff_x, eff_y, aux, cyl, out, dt, w[o_scr:o_end], rest_path)
    i = int(w[o_ni])
    if i >= NOISE_ROWS:  # the caller refills the block (numpy's seeded generator) before this
        raise ValueError("noise block exhausted")
    w[o_ni] = i + 1
    z = w[o_noise + N_NOISE * i : o_noise + N_NOISE * (i + 1)]
    sensor_vector_into(x, aux, out, p, p[P_SPDTO], z, False, w[o_sens:o_ni])
