"""Right-hand side of the crank-angle model: eq. (6)-(18), (21), (27)-(40) composed of the sub-models.

:func:`rhs` is a pure function of (state, inputs, parameters, modes); the modes
are only read.  Every physical formula is a function of :mod:`plant_sim.engine`,
:mod:`plant_sim.combustion`, :mod:`plant_sim.drivetrain` or
:mod:`plant_sim.electrical` (numba inlines them); this module wires them to the
state layout of :mod:`plant_sim.core.layout`.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from plant_sim.combustion import (
    double_wiebe_rate_bounded, gas_temperature, heat_release_rate, leak_pressure_rate, mean_piston_speed,
    pressure_rate, ring_leak_flow, wall_area,
    wall_heat_rate, wall_temperature_K, woschni_coefficient, woschni_combustion_velocity, woschni_gas_velocity
)
from plant_sim.core.layout import (
    A_LOCKED, A_PINION, A_STUCK, C_BURN, C_CLOSED, C_COFF, C_KP, C_MF, C_PREF, C_SOFF, C_TH0D, C_TH0P,
    C_TREF, C_VREF, O_I_ALT, O_I_BAT, O_I_START, O_OCV, O_OMEGA_DOT, O_QIN, O_TAU_ALT, O_TAU_BELT, O_TAU_CLUTCH,
    O_TAU_DRIVE, O_TAU_FR, O_TAU_IND, O_TAU_INER, O_TAU_S, O_TAU_STATIC, O_V_BAT, P_ABAND, P_ACUT, P_ADER, P_ADRAG,
    P_AFR1, P_AFR2, P_AFR3, P_ALEAK, P_ANC, P_APIS, P_ARATED, P_ATREF, P_BFR1, P_BFR2, P_BFR3, P_BORE, P_CB, P_CCOM,
    P_EETA, P_EFR, P_EILIM, P_EKT, P_ENMAX, P_EPMAX, P_ERW, P_ETAC, P_ETAU, P_ETMAX, P_FEPS, P_GAMMA, P_HL, P_ISOL,
    P_J1, P_J2, P_JESS, P_JS, P_KB, P_KFR0, P_KMIN, P_KS, P_KT, P_LHV, P_LROD, P_LS, P_MREC, P_PAMB, P_QBAT, P_R1,
    P_R2, P_RBAT, P_RC, P_RCHG, P_RCR, P_RG, P_RGAS, P_RS, P_RSOC, P_RTC, P_SFAC, P_SOCMIN, P_STFR, P_STROKE,
    P_THBAND, P_THC, P_THFRAC, P_THOPEN, P_THRAD, P_THUA, P_TWRISE, P_VCL, P_WAD, P_WAP, P_WC1, P_WC2, P_WDD, P_WDP,
    P_WENDD, P_WENDP, P_WMD, P_WMP, P_WOSK, U_ALT_EN, U_BELT, U_I_LOAD, U_LOAD, U_MODE, U_SOLENOID, U_TAU_CMD,
    U_T_AMB, U_VREF, X_BELT, X_E_START, X_FUEL, X_I_S, X_OMEGA, X_OMEGA_ALT, X_OMEGA_S, X_P0, X_SOC, X_TAU_ESS,
    X_THETA, X_T_COOL
)
from plant_sim.drivetrain import (
    PINION_ENGAGED, belt_torques, clutch_torque_locked, dc_motor_current_rate, dc_motor_torque, ess_torque_target
)
from plant_sim.electrical import (
    alternator_max_current, alternator_torque, battery_ocv, battery_resistance, charge_resistance, interp,
    network_solve, soc_rate
)
from plant_sim.engine import (
    breakaway_torque, coolant_temperature_rate, crank_root, crank_slider_sc, cycle_position, cylinder_volume_at,
    cylinder_volume_rate, friction_coefficient, friction_torque, indicated_torque, polytropic_pressure,
    reciprocating_inertia, reciprocating_torque, smooth_sign
)


@njit(cache=True, error_model="numpy", _nrt=False)
def friction_coefficients(temp_C: float, p: np.ndarray) -> tuple[float, float, float]:
    """kfr1..kfr3 from eq. (18) at the coolant temperature."""
    k1 = max(friction_coefficient(p[P_AFR1], p[P_BFR1], temp_C), p[P_KMIN])
    k2 = max(friction_coefficient(p[P_AFR2], p[P_BFR2], temp_C), 0.0)
    k3 = max(friction_coefficient(p[P_AFR3], p[P_BFR3], temp_C), 0.0)
    return k1, k2, k3


@njit(cache=True, error_model="numpy")
def rhs(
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
) -> None:
    """Time derivatives ``dx`` of the crank-angle model and its algebraic outputs ``out``.

    Pure in (x, u, p, modes): the modes (``aux``, ``cyl``) are only read.
    """
    theta = x[X_THETA]
    rhs_sc(x, u, p, offs, ocv_x, ocv_y, eff_x, eff_y, aux, cyl, dx, out, math.sin(theta), math.cos(theta))



@njit(cache=True, error_model="numpy", _nrt=False)
def rhs_sc(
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
    s0: float,
    c0: float,
) -> None:
    """:func:`rhs` with ``s0, c0`` = sin and cos of the crank angle ``x[X_THETA]`` given.

    The integrator takes sin and cos directly once per control period and passes those of
    the sub-steps and RK stages from :func:`plant_sim.core.integrator.sincos_shifted`.
    """
    tau_ind, sum_pg, j_rec, rec_w2, q_in_total = _cylinders(x, p, offs, cyl, dx, s0, c0)
    _rhs_tail(x, u, p, ocv_x, ocv_y, eff_x, eff_y, aux, dx, out, tau_ind, sum_pg, j_rec, rec_w2, q_in_total)


@njit(cache=True, error_model="numpy", _nrt=False)
def _cylinders(
    x: np.ndarray, p: np.ndarray, offs: np.ndarray, cyl: np.ndarray, dx: np.ndarray, s0: float, c0: float
) -> tuple[float, float, float, float, float]:
    """The cylinders' part of :func:`rhs_sc`, eq. (11)-(16), (19)-(35): their pressure and mass
    rates into ``dx``; returns (indicated torque, sum of gauge pressures, reciprocating inertia,
    its theta-dot^2 torque, heat release rate)."""
    ncyl = offs.shape[0]
    theta = x[X_THETA]
    w = x[X_OMEGA]
    pamb = p[P_PAMB]
    r = p[P_RCR]
    lrod = p[P_LROD]
    lam = lrod / r
    vcl = p[P_VCL]
    ccom = p[P_CCOM]

    # --- cylinders: eq. (11)-(16), (19)-(35)
    tau_ind = 0.0
    sum_pg = 0.0
    j_rec = 0.0
    rec_w2 = 0.0
    q_in_total = 0.0
    mrec = p[P_MREC]
    vd = vcl * (ccom - 1.0)
    hl = p[P_HL] > 0.5
    sn2_prev = -1.0
    sq = 1.0
    isq = 1.0
    iqsq = 1.0
    for c in range(ncyl):
        # sin/cos of the cylinder's angle from those of cylinder 1 and the constant phase offset
        sn = s0 * cyl[c, C_COFF] - c0 * cyl[c, C_SOFF]
        cs = c0 * cyl[c, C_COFF] + s0 * cyl[c, C_SOFF]
        sn2 = sn * sn
        if sn2 != sn2_prev:  # cylinders 180 deg apart share sin^2: one root and reciprocals for both
            sq, isq, iqsq = crank_root(sn, lam)
            sn2_prev = sn2
        xpis, dxdth, d2x = crank_slider_sc(sn, cs, r, lrod, sq, isq, iqsq)  # eq. (16) and its derivatives
        j_rec += reciprocating_inertia(mrec, dxdth)  # eq. (15): the theta-ddot part of the inertia force
        rec_w2 += reciprocating_torque(mrec, dxdth, d2x, w)  # eq. (15): the theta-dot^2 part
        if cyl[c, C_CLOSED] > 0.5:
            pc = x[X_P0 + c]
            tau_c, qin = _closed_cylinder(c, x, p, offs, cyl, dx, theta, w, xpis, dxdth, vd, hl)
            tau_ind += tau_c
            if pc > pamb:
                sum_pg += pc - pamb
            if cyl[c, C_BURN] > 0.5:
                q_in_total += qin
        else:
            dx[X_P0 + c] = 0.0
            dx[X_P0 + ncyl + c] = 0.0
    return tau_ind, sum_pg, j_rec, rec_w2, q_in_total



def kin_size(ncyl: int) -> int:
    """Length of the kinematics cache of :func:`rest_kinematics`."""
    return 2 * ncyl + 2


@njit(cache=True, error_model="numpy", _nrt=False)
def rest_kinematics(x: np.ndarray, p: np.ndarray, offs: np.ndarray, cyl: np.ndarray, s0: float, c0: float, kin: np.ndarray) -> None:
    """The crank kinematics of :func:`_cylinders` at the present angle and speed into ``kin``:
    piston position and lever per cylinder, then the reciprocating inertia and its theta-dot^2
    torque - the same operations in the same order, so the same floats.

    :func:`rhs_rest` reads them while the engine is stuck at rest (angle and speed constant)."""
    ncyl = offs.shape[0]
    w = x[X_OMEGA]
    r = p[P_RCR]
    lrod = p[P_LROD]
    lam = lrod / r
    mrec = p[P_MREC]
    j_rec = 0.0
    rec_w2 = 0.0
    sn2_prev = -1.0
    sq = 1.0
    isq = 1.0
    iqsq = 1.0
    for c in range(ncyl):
        sn = s0 * cyl[c, C_COFF] - c0 * cyl[c, C_SOFF]
        cs = c0 * cyl[c, C_COFF] + s0 * cyl[c, C_SOFF]
        sn2 = sn * sn
        if sn2 != sn2_prev:
            sq, isq, iqsq = crank_root(sn, lam)
            sn2_prev = sn2
        xpis, dxdth, d2x = crank_slider_sc(sn, cs, r, lrod, sq, isq, iqsq)
        j_rec += reciprocating_inertia(mrec, dxdth)
        rec_w2 += reciprocating_torque(mrec, dxdth, d2x, w)
        kin[2 * c] = xpis
        kin[2 * c + 1] = dxdth
    kin[2 * ncyl] = j_rec
    kin[2 * ncyl + 1] = rec_w2


@njit(cache=True, error_model="numpy", _nrt=False)
def rhs_rest(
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
    kin: np.ndarray,
) -> None:
    """:func:`rhs_sc` with the crank kinematics from ``kin`` (:func:`rest_kinematics` at this
    angle and speed): the same derivatives and outputs while neither changes (engine at rest)."""
    ncyl = offs.shape[0]
    theta = x[X_THETA]
    w = x[X_OMEGA]
    pamb = p[P_PAMB]
    vd = p[P_VCL] * (p[P_CCOM] - 1.0)
    hl = p[P_HL] > 0.5
    tau_ind = 0.0
    sum_pg = 0.0
    q_in_total = 0.0
    for c in range(ncyl):
        if cyl[c, C_CLOSED] > 0.5:
            pc = x[X_P0 + c]
            tau_c, qin = _closed_cylinder(c, x, p, offs, cyl, dx, theta, w, kin[2 * c], kin[2 * c + 1], vd, hl)
            tau_ind += tau_c
            if pc > pamb:
                sum_pg += pc - pamb
            if cyl[c, C_BURN] > 0.5:
                q_in_total += qin
        else:
            dx[X_P0 + c] = 0.0
            dx[X_P0 + ncyl + c] = 0.0
    _rhs_tail(x, u, p, ocv_x, ocv_y, eff_x, eff_y, aux, dx, out, tau_ind, sum_pg, kin[2 * ncyl], kin[2 * ncyl + 1], q_in_total)

@njit(cache=True, error_model="numpy", _nrt=False)
def _closed_cylinder(
    c: int,
    x: np.ndarray,
    p: np.ndarray,
    offs: np.ndarray,
    cyl: np.ndarray,
    dx: np.ndarray,
    theta: float,
    w: float,
    xpis: float,
    dxdth: float,
    vd: float,
    hl: bool,
) -> tuple[float, float]:
    """One closed cylinder at piston position ``xpis`` (lever ``dxdth``): its pressure and mass
    rates into ``dx``, eq. (12), (19)-(35), (27a)-(27b); returns (indicated torque eq. (11), heat
    release rate eq. (28), 0 unless burning)."""
    ncyl = offs.shape[0]
    pamb = p[P_PAMB]
    apis = p[P_APIS]
    vcl = p[P_VCL]
    gam = p[P_GAMMA]
    t_cool = x[X_T_COOL]
    aleak = p[P_ALEAK]
    t_case = t_cool + 273.15  # crankcase gas at the coolant (oil) temperature
    pc = x[X_P0 + c]
    tau_c = indicated_torque(pc, pamb, apis, dxdth)  # eq. (11)
    v = cylinder_volume_at(xpis, vcl, apis)  # eq. (13)
    dv = cylinder_volume_rate(apis, dxdth, w)
    dq = 0.0
    qin = 0.0
    if cyl[c, C_BURN] > 0.5:
        # eq. (29), a phase skipped once burnt out (its rate is 0 there)
        xb = double_wiebe_rate_bounded(
            cycle_position(theta, offs[c]),
            cyl[c, C_KP],
            cyl[c, C_TH0P],
            p[P_WDP],
            p[P_WAP],
            p[P_WMP],
            p[P_WENDP],
            cyl[c, C_TH0D],
            p[P_WDD],
            p[P_WAD],
            p[P_WMD],
            p[P_WENDD],
        )
        qin = heat_release_rate(cyl[c, C_MF], p[P_LHV], p[P_ETAC], xb, w)  # eq. (28)
        dq += qin
    mc = x[X_P0 + ncyl + c]
    tg = gas_temperature(pc, v, mc, p[P_RGAS])  # eq. (21)
    if hl:
        # eq. (34); the combustion term only while burning (Woschni: cg = 0 in compression)
        u_comb = 0.0
        if cyl[c, C_BURN] > 0.5:
            pmot = polytropic_pressure(cyl[c, C_PREF], cyl[c, C_VREF], v, gam)  # P* from eq. (12)
            u_comb = woschni_combustion_velocity(p[P_WC2], vd, cyl[c, C_TREF], cyl[c, C_PREF], cyl[c, C_VREF], pc, pmot)
        ug = woschni_gas_velocity(mean_piston_speed(w, p[P_STROKE]), p[P_WC1], u_comb)
        if ug > 0.0:
            hg = woschni_coefficient(p[P_WOSK], pc * 1e-5, tg, ug)  # eq. (33)
            ag = wall_area(xpis, p[P_BORE], apis, vcl)
            dq -= wall_heat_rate(ag, hg, tg, wall_temperature_K(t_cool, p[P_TWRISE]))  # eq. (32)
    dp = pressure_rate(pc, v, dv, dq, gam)  # eq. (27)
    mdot = 0.0
    if aleak > 0.0:  # leak-down / blow-by past the rings, eq. (27a)-(27b)
        mdot = ring_leak_flow(pc, tg, pamb, t_case, aleak, gam, p[P_RGAS])
        dp += leak_pressure_rate(mdot, tg, t_case, v, gam, p[P_RGAS])
    dx[X_P0 + c] = dp
    dx[X_P0 + ncyl + c] = -mdot
    return tau_c, qin


@njit(cache=True, error_model="numpy", _nrt=False)
def _rhs_tail(
    x: np.ndarray,
    u: np.ndarray,
    p: np.ndarray,
    ocv_x: np.ndarray,
    ocv_y: np.ndarray,
    eff_x: np.ndarray,
    eff_y: np.ndarray,
    aux: np.ndarray,
    dx: np.ndarray,
    out: np.ndarray,
    tau_ind: float,
    sum_pg: float,
    j_rec: float,
    rec_w2: float,
    q_in_total: float,
) -> None:
    """:func:`rhs_sc` after the cylinders: friction, belt, electrical network, starter, crank
    dynamics and coolant, eq. (6)-(10), (17)-(18), (37)-(40); the outputs into ``out``."""
    w = x[X_OMEGA]
    t_cool = x[X_T_COOL]
    t_amb = u[U_T_AMB]

    # --- friction, eq. (17)-(18); the pumps' drag (tau_L >= 0) opposes motion like friction
    k1, k2, k3 = friction_coefficients(t_cool, p)
    tau_load = u[U_LOAD]
    tau_fr = friction_torque(sum_pg, w, p[P_KFR0], k1, k2, k3, p[P_FEPS]) + tau_load * smooth_sign(w, p[P_FEPS])
    tau_static = breakaway_torque(p[P_SFAC], k1, tau_load, p[P_KFR0], sum_pg)

    # --- belt, eq. (6)
    w2 = x[X_OMEGA_ALT]
    r1 = p[P_R1]
    r2 = p[P_R2]
    if u[U_BELT] > 0.5:
        tb1, tb2 = belt_torques(x[X_BELT], r1 * w - r2 * w2, r1, r2, p[P_KB], p[P_CB])
        dx[X_BELT] = r1 * w - r2 * w2
    else:
        tb1 = 0.0
        tb2 = 0.0
        dx[X_BELT] = 0.0

    # --- electrical network: battery, alternator, starter, eq. (37)-(40)
    soc = x[X_SOC]
    ocv = battery_ocv(soc, ocv_x, ocv_y)
    rb = battery_resistance(soc, t_amb, p[P_RBAT], p[P_RSOC], p[P_RTC])
    battery_mode = u[U_MODE] < 0.5
    pinion = aux[A_PINION]
    i_sol = p[P_ISOL] if u[U_SOLENOID] > 0.5 else 0.0
    contact = battery_mode and pinion == PINION_ENGAGED and u[U_SOLENOID] > 0.5
    i_s = x[X_I_S] if contact else 0.0
    i_fixed = i_sol + u[U_I_LOAD] + i_s
    n_alt = w2 * 30.0 / math.pi
    i_amax = 0.0
    if u[U_ALT_EN] > 0.5:
        i_amax = alternator_max_current(n_alt, t_amb, p[P_ARATED], p[P_ACUT], p[P_ANC], p[P_ADER], p[P_ATREF])
    ws = x[X_OMEGA_S]
    v_bus, i_ess, i_alt, tau_ess = network_solve(
        ocv,
        rb,
        charge_resistance(rb, soc, p[P_RCHG]),
        i_fixed,
        i_amax,
        u[U_VREF],
        p[P_ABAND],
        not battery_mode,
        x[X_TAU_ESS],
        ws,
        p[P_ETMAX],
        p[P_EPMAX],
        p[P_EILIM],
        p[P_EKT],
        p[P_ERW],
        p[P_EETA],
        p[P_ENMAX],
    )
    i_bat = i_fixed + i_ess - i_alt  # eq. (39), discharge positive
    dx[X_SOC] = soc_rate(i_bat, p[P_QBAT])  # eq. (40)
    if soc <= p[P_SOCMIN] and dx[X_SOC] < 0.0:
        dx[X_SOC] = 0.0

    # starter motor torque and its own dynamics
    if battery_mode:
        js = p[P_JS]
        tau_s = dc_motor_torque(i_s, p[P_KT])  # eq. (38)
        tau_s_fr = p[P_STFR] * smooth_sign(ws, p[P_FEPS])
        if contact:
            dx[X_I_S] = dc_motor_current_rate(v_bus - i_s * p[P_RC], i_s, ws, p[P_RS], p[P_LS], p[P_KS])  # eq. (37)
        else:
            dx[X_I_S] = 0.0
        dx[X_TAU_ESS] = -x[X_TAU_ESS] / p[P_ETAU]
        i_start = i_s
    else:
        js = p[P_JESS]
        tau_s = tau_ess
        tau_s_fr = p[P_EFR] * smooth_sign(ws, p[P_FEPS])
        target = ess_torque_target(
            u[U_TAU_CMD], ws, v_bus, p[P_ETMAX], p[P_EPMAX], p[P_EILIM], p[P_EKT], p[P_ERW], p[P_EETA], p[P_ENMAX]
        )
        dx[X_TAU_ESS] = (target - tau_ess) / p[P_ETAU]
        dx[X_I_S] = -x[X_I_S] / p[P_LS] * p[P_RS]
        i_start = i_ess
    dx[X_E_START] = v_bus * i_start

    # alternator torque and pulley, eq. (6) second row
    eff = interp(n_alt, eff_x, eff_y)
    tau_a = alternator_torque(i_alt, v_bus, w2, eff, p[P_ADRAG], smooth_sign(w2, p[P_FEPS]))

    # --- crank dynamics, eq. (6) first row with (10), (14)-(15) and the gear (7)
    rg = p[P_RG]
    locked = aux[A_LOCKED] > 0.5 and pinion == PINION_ENGAGED
    j_eff = p[P_J1] + j_rec
    tau_gear = 0.0
    if locked:
        j_eff += rg * rg * js
        tau_gear = rg * (tau_s - tau_s_fr)  # eq. (7)
    tau_engine = tau_ind - rec_w2 - tau_fr  # eq. (10) without the theta-ddot inertia part (in j_eff)
    tau_total = tau_engine + tb1 + tau_gear
    if aux[A_STUCK] > 0.5:
        wdot = 0.0
        dx[X_THETA] = 0.0
    else:
        wdot = tau_total / j_eff
        dx[X_THETA] = w
    dx[X_OMEGA] = wdot
    if locked:
        dx[X_OMEGA_S] = rg * wdot
        tau_cl = clutch_torque_locked(tau_s - tau_s_fr, js, rg, wdot)
    else:
        dx[X_OMEGA_S] = (tau_s - tau_s_fr) / js
        tau_cl = 0.0
    if u[U_BELT] > 0.5:
        dx[X_OMEGA_ALT] = (-tau_a + tb2) / p[P_J2]
    else:
        dx[X_OMEGA_ALT] = -tau_a / p[P_J2]

    # --- thermal (lumped coolant), slow
    dx[X_T_COOL] = coolant_temperature_rate(
        q_in_total, t_cool, t_amb, p[P_THFRAC], p[P_THUA], p[P_THRAD], p[P_THOPEN], p[P_THBAND], p[P_THC]
    )
    dx[X_FUEL] = 0.0

    out[O_TAU_IND] = tau_ind
    out[O_TAU_FR] = tau_fr
    out[O_TAU_DRIVE] = tau_ind + tb1 + tau_gear
    out[O_TAU_STATIC] = tau_static
    out[O_TAU_CLUTCH] = tau_cl
    out[O_V_BAT] = v_bus
    out[O_I_BAT] = i_bat
    out[O_I_ALT] = i_alt
    out[O_I_START] = i_start
    out[O_TAU_S] = tau_s
    out[O_TAU_ALT] = tau_a
    out[O_OMEGA_DOT] = wdot
    out[O_QIN] = q_in_total
    out[O_TAU_INER] = rec_w2 + j_rec * wdot
    out[O_TAU_BELT] = tb1
    out[O_OCV] = ocv


