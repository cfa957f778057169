"""Compiled integrator core of the crank-angle-resolved plant ("Model 1").

State, inputs and parameters are flat float64 arrays so that numba can compile
one fixed-step RK4 loop (see README "Why numba" for the measurements).  The
right-hand side :func:`rhs` is a pure function of (state, inputs, parameters,
modes); discrete modes change only between RK4 sub-steps in
:func:`handle_events`:

* valve events per cylinder (IVC closes the cylinder with the intake charge,
  EVO opens it to ambient), start of injection (latches fuel mass, ignition
  delay (31) and premixed fraction (30));
* pinion meshing (solenoid), over-running clutch lock/unlock (eq. (9), with
  angular momentum conserved when it locks), engine stick/breakaway at rest;
* 60-2 tooth-wheel edges (times interpolated inside the sub-step).

Sub-step size: each control period is split into equal RK4 steps no larger than
``integrator.max_step_deg`` of crank angle and ``integrator.max_step_s``.

The Plant calls :func:`advance_packed` once per control period on one work array
(state, inputs, modes, outputs, sensor slots, noise block, stage vectors; see
:func:`work_layout`) and one packed parameter array (:class:`CoreArrays`), so the
call has four arguments and allocates nothing.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from plant_sim.combustion import (
    ignition_delay_ms,
    mean_piston_speed,
    pressure_rate,
    wall_area,
    watson_premixed_fraction,
    wiebe_burnout,
    wiebe_rate,
    woschni_coefficient,
    woschni_gas_velocity,
)
from plant_sim.drivetrain import (
    PINION_ENGAGED,
    PINION_MESHING,
    PINION_OUT,
    belt_torques,
    clutch_frees,
    clutch_locks,
    clutch_torque_locked,
    dc_motor_current_rate,
    ess_torque_target,
    locking_speed,
)
from plant_sim.electrical import (
    alternator_current,
    alternator_max_current,
    alternator_torque,
    battery_ocv,
    battery_resistance,
    bus_solve,
    charge_resistance,
    interp,
    soc_rate,
)
from plant_sim.engine import (
    crank_lever,
    cylinder_volume,
    cylinder_volume_derivative,
    friction_coefficient,
    friction_torque,
    indicated_torque,
    piston_acceleration_factor,
    piston_position,
    polytropic_pressure,
    smooth_sign,
)
from plant_sim.params import PlantParams

TWO_PI = 2.0 * math.pi
FOUR_PI = 4.0 * math.pi
INV_FOUR_PI = 1.0 / FOUR_PI  # the cycle count of an angle by multiplication (a division per test otherwise)
DEG = math.pi / 180.0

# ----------------------------------------------------------------------------- state layout
X_THETA = 0  # crank angle of cylinder 1 [rad], unwrapped, 0 = TDC firing of cylinder 1
X_OMEGA = 1  # engine speed [rad/s]
X_BELT = 2  # belt stretch R1*theta1 - R2*theta2 [m]
X_OMEGA_ALT = 3  # alternator pulley speed [rad/s]
X_OMEGA_S = 4  # starter motor speed [rad/s]
X_I_S = 5  # conventional starter current [A]
X_TAU_ESS = 6  # ESS motor air-gap torque [N m]
X_SOC = 7  # battery state of charge [-]
X_FUEL = 8  # fuel injected, cumulative [kg]
X_E_START = 9  # electrical energy drawn by the starter, cumulative [J]
X_T_COOL = 10  # coolant / engine temperature [degC]
X_P0 = 11  # cylinder pressures start here (cylinder number order 1..n) [Pa]
N_FIXED = 11

# ----------------------------------------------------------------------------- inputs
U_SOLENOID = 0
U_MODE = 1  # 0 = battery-fed conventional starter, 1 = ESS torque motor
U_TAU_CMD = 2
U_INJ = 3
U_FUEL = 4  # kg per stroke
U_LOAD = 5  # N m drag
U_ALT_EN = 6
U_VREF = 7
U_T_AMB = 8
U_I_LOAD = 9  # electrical load current A
U_BELT = 10  # 1 = belt connected
N_U = 11

# ----------------------------------------------------------------------------- modes / aux
A_T = 0  # simulated time [s]
A_PINION = 1
A_MESH_TIMER = 2
A_LOCKED = 3
A_STUCK = 4
A_EDGE_T = 5  # time of the last real tooth edge
A_EDGE_N = 6  # tooth index (unwrapped) of the last real tooth edge
A_PREV_T = 7
A_PREV_N = 8
A_SYNC = 9  # 1 once the gap has been seen
A_EDGES = 10  # number of real edges seen
A_NSUB = 11  # sub-steps in the last control period
A_RES = 12  # 0 crank-angle model, 1 mean-value model
A_MESH_T = 13  # instant the pinion last meshed [s]
N_AUX = 14

# per-cylinder mode table
C_CLOSED = 0
C_MTRAP = 1  # trapped mass [kg]
C_PREF = 2  # reference (IVC) state for the motored pressure P* of eq. (34)
C_VREF = 3
C_TREF = 4
C_BURN = 5
C_MF = 6  # latched fuel mass [kg]
C_TH0P = 7  # premixed start [rad, cycle position]
C_TH0D = 8
C_KP = 9
C_PHI = 10
C_TIGN = 11  # ignition delay [ms] of the last injection
C_PMAX = 12  # peak pressure of the current cycle [Pa]
C_PMAX_LAST = 13  # peak pressure of the last completed cycle [Pa]
C_SOFF = 14  # sin and cos of the cylinder's phase offset (constant; saves trig in rhs)
C_COFF = 15
N_CYL_COLS = 16

# ----------------------------------------------------------------------------- outputs of rhs
O_TAU_IND = 0
O_TAU_FR = 1
O_TAU_DRIVE = 2
O_TAU_STATIC = 3
O_TAU_CLUTCH = 4
O_V_BAT = 5
O_I_BAT = 6
O_I_ALT = 7
O_I_START = 8  # battery-side starter current
O_TAU_S = 9  # starter motor torque
O_TAU_ALT = 10
O_OMEGA_DOT = 11
O_QIN = 12  # heat release rate, all cylinders [W]
O_TAU_INER = 13
O_TAU_BELT = 14
O_OCV = 15
N_OUT = 16

# ----------------------------------------------------------------------------- parameters
_PNAMES = (
    "J1 JS JESS J2 RG R1 R2 KB CB NCYL RCR LROD APIS VCL CCOM BORE STROKE MREC IVC EVO SOI TRISE "
    "GAMMA RGAS LHV AFR ETAC WAP WMP WDP WAD WMD WDD WOFF WATA WATB WATC HL WC1 WC2 TWRISE MFMAX "
    "KFR0 AFR1 BFR1 AFR2 BFR2 AFR3 BFR3 SFAC FEPS KMIN "
    "RS LS KS KT RC STFR SSAT "
    "ETMAX EPMAX EILIM EKT ERW EETA ETAU EFR ENMAX "
    "ARATED ACUT ANC ABAND ADER ATREF ADRAG "
    "QBAT RBAT RSOC RTC SOCMIN "
    "THC THFRAC THUA THRAD THOPEN THBAND "
    "TOOTHN TOOTHMISS TOOTH0 "
    "PAMB HDEG HMAX MESHDELAY ISOL LOCKTOL RCHG METHOD "
    "WOSK NOCV NEFF SPDTO WENDP WENDD VIVC VEVO"
).split()
N_P = len(_PNAMES)
# index constants in _PNAMES order (checked below)
P_J1, P_JS, P_JESS, P_J2, P_RG, P_R1, P_R2, P_KB, P_CB, P_NCYL = range(10)
(P_RCR, P_LROD, P_APIS, P_VCL, P_CCOM, P_BORE, P_STROKE, P_MREC, P_IVC, P_EVO, P_SOI, P_TRISE) = range(10, 22)
(P_GAMMA, P_RGAS, P_LHV, P_AFR, P_ETAC, P_WAP, P_WMP, P_WDP, P_WAD, P_WMD, P_WDD, P_WOFF) = range(22, 34)
(P_WATA, P_WATB, P_WATC, P_HL, P_WC1, P_WC2, P_TWRISE, P_MFMAX) = range(34, 42)
(P_KFR0, P_AFR1, P_BFR1, P_AFR2, P_BFR2, P_AFR3, P_BFR3, P_SFAC, P_FEPS, P_KMIN) = range(42, 52)
(P_RS, P_LS, P_KS, P_KT, P_RC, P_STFR, P_SSAT) = range(52, 59)
(P_ETMAX, P_EPMAX, P_EILIM, P_EKT, P_ERW, P_EETA, P_ETAU, P_EFR, P_ENMAX) = range(59, 68)
(P_ARATED, P_ACUT, P_ANC, P_ABAND, P_ADER, P_ATREF, P_ADRAG) = range(68, 75)
(P_QBAT, P_RBAT, P_RSOC, P_RTC, P_SOCMIN) = range(75, 80)
(P_THC, P_THFRAC, P_THUA, P_THRAD, P_THOPEN, P_THBAND) = range(80, 86)
(P_TOOTHN, P_TOOTHMISS, P_TOOTH0) = range(86, 89)
(P_PAMB, P_HDEG, P_HMAX, P_MESHDELAY, P_ISOL, P_LOCKTOL, P_RCHG, P_METHOD) = range(89, 97)
P_WOSK = 97  # derived: the constant 129.8 D^-0.2 of eq. (33), not recomputed per evaluation
P_NOCV, P_NEFF = 98, 99  # lengths of the OCV and alternator-efficiency maps in the packed array
P_SPDTO = 100  # sensors.speed_timeout_s
P_WENDP, P_WENDD = 101, 102  # derived: crank angle after its start beyond which a Wiebe phase has burnt out
P_VIVC, P_VEVO = 103, 104  # derived: cylinder volume at IVC and at EVO, eq. (13)
assert N_P == 105
for _i, _n in enumerate(_PNAMES):
    assert globals()["P_" + _n] == _i, _n


class CoreArrays:
    """The parameter arrays the compiled core takes (built once per PlantParams)."""

    def __init__(self, params: PlantParams) -> None:
        e, b, g, c, f = params.engine, params.belt, params.gear, params.combustion, params.friction
        s, es, a, bat, th = params.starter, params.ess_starter, params.alternator, params.battery, params.thermal
        sen = params.sensors
        v = {
            "J1": params.crank_inertia_kgm2,
            "JS": s.inertia_kgm2,
            "JESS": es.inertia_kgm2,
            "J2": params.alternator_inertia_kgm2,
            "RG": g.ratio,
            "R1": b.crank_pulley_radius_m,
            "R2": b.alternator_pulley_radius_m,
            "KB": b.stiffness_N_per_m,
            "CB": b.damping_N_s_per_m,
            "NCYL": e.cylinders,
            "RCR": e.crank_radius_m,
            "LROD": e.rod_length_m,
            "APIS": math.pi / 4.0 * e.bore_m**2,
            "VCL": (math.pi / 4.0 * e.bore_m**2 * e.stroke_m) / (e.compression_ratio - 1.0),
            "CCOM": e.compression_ratio,
            "BORE": e.bore_m,
            "STROKE": e.stroke_m,
            "MREC": e.reciprocating_mass_kg,
            "IVC": e.ivc_deg * DEG,
            "EVO": e.evo_deg * DEG,
            "SOI": c.soi_deg * DEG,
            "TRISE": e.intake_temp_rise_K,
            "GAMMA": c.gamma,
            "RGAS": c.gas_constant_J_per_kgK,
            "LHV": c.fuel_lhv_J_per_kg,
            "AFR": c.stoich_air_fuel_ratio,
            "ETAC": c.combustion_efficiency,
            "WAP": c.wiebe_a_premixed,
            "WMP": c.wiebe_m_premixed,
            "WDP": c.wiebe_duration_premixed_deg * DEG,
            "WAD": c.wiebe_a_diffusion,
            "WMD": c.wiebe_m_diffusion,
            "WDD": c.wiebe_duration_diffusion_deg * DEG,
            "WOFF": c.diffusion_start_offset_deg * DEG,
            "WATA": c.watson_a,
            "WATB": c.watson_b,
            "WATC": c.watson_c,
            "HL": 1.0 if c.heat_loss else 0.0,
            "WC1": c.woschni_c1,
            "WC2": c.woschni_c2_m_per_sK,
            "TWRISE": c.wall_temp_rise_K,
            "MFMAX": c.max_fuel_mg_per_stroke * 1e-6,
            "KFR0": f.kfr0_Nm_per_Pa,
            "AFR1": f.afr1_Nm,
            "BFR1": f.bfr1_Nm_per_degC,
            "AFR2": f.afr2_Nm_s_per_rad,
            "BFR2": f.bfr2_Nm_s_per_rad_degC,
            "AFR3": f.afr3_Nm_s2_per_rad2,
            "BFR3": f.bfr3_Nm_s2_per_rad2_degC,
            "SFAC": f.static_factor,
            "FEPS": f.regularisation_speed_rad_s,
            "KMIN": f.min_kfr_Nm,
            "RS": s.armature_resistance_ohm,
            "LS": s.inductance_H,
            "KS": s.emf_constant_V_s_per_rad,
            "KT": s.torque_constant_Nm_per_A,
            "RC": s.cable_resistance_ohm,
            "STFR": s.friction_Nm,
            "SSAT": s.saturation_speed_rpm * math.pi / 30.0,
            "ETMAX": es.max_torque_Nm,
            "EPMAX": es.max_power_W,
            "EILIM": es.dc_current_limit_A,
            "EKT": es.torque_constant_Nm_per_A,
            "ERW": es.winding_resistance_ohm,
            "EETA": es.inverter_efficiency,
            "ETAU": es.torque_time_constant_s,
            "EFR": es.friction_Nm,
            "ENMAX": es.max_speed_rpm * math.pi / 30.0,
            "ARATED": a.rated_current_A,
            "ACUT": a.cutin_speed_rpm,
            "ANC": a.speed_constant_rpm,
            "ABAND": a.regulation_band_V,
            "ADER": a.derate_per_degC,
            "ATREF": a.derate_reference_temp_C,
            "ADRAG": a.drag_torque_Nm,
            "QBAT": bat.capacity_Ah * 3600.0 * bat.parallel_count,
            "RBAT": bat.internal_resistance_ohm / bat.parallel_count,
            "RSOC": bat.resistance_soc_factor,
            "RTC": bat.resistance_temp_coeff_per_degC,
            "SOCMIN": bat.min_soc,
            "THC": th.heat_capacity_J_per_K,
            "THFRAC": th.fuel_heat_to_coolant_fraction,
            "THUA": th.loss_conductance_W_per_K,
            "THRAD": th.radiator_conductance_W_per_K,
            "THOPEN": th.thermostat_open_C,
            "THBAND": th.thermostat_band_K,
            "TOOTHN": sen.tooth_count,
            "TOOTHMISS": sen.missing_teeth,
            "TOOTH0": sen.first_tooth_deg * DEG,
            "PAMB": params.ambient.pressure_Pa,
            "HDEG": params.integrator.max_step_deg * DEG,
            "HMAX": params.integrator.max_step_s,
            "MESHDELAY": g.engage_delay_s,
            "ISOL": g.solenoid_current_A,
            "LOCKTOL": g.lock_speed_tolerance_rad_s,
            "RCHG": bat.charge_acceptance_factor,
            "METHOD": {"rk4": 4, "rk3": 3, "rk2": 2}[params.integrator.method],
            "WOSK": 129.8 * e.bore_m ** (-0.2),  # eq. (33), as in combustion.woschni_coefficient
            "NOCV": len(bat.ocv_soc),
            "NEFF": len(a.efficiency_speed_rpm),
            "SPDTO": sen.speed_timeout_s,
            # 1.0001 x the burn-out position: wiebe_rate is exactly 0 beyond (rhs skips its exp and log)
            "WENDP": 1.0001 * wiebe_burnout(c.wiebe_a_premixed, c.wiebe_m_premixed) * c.wiebe_duration_premixed_deg * DEG,
            "WENDD": 1.0001 * wiebe_burnout(c.wiebe_a_diffusion, c.wiebe_m_diffusion) * c.wiebe_duration_diffusion_deg * DEG,
        }
        # phase offset of each cylinder (by cylinder number) behind cylinder 1
        offs = np.zeros(e.cylinders)
        for k, cyl in enumerate(e.firing_order):
            offs[cyl - 1] = k * e.firing_interval_deg * DEG
        # one packed array [p | offsets | OCV map | efficiency map] (see unpack_params): the
        # per-period compiled call then takes 4 arguments instead of 14 (numba's dispatch
        # costs ~50 ns per array argument); the attributes below are views into it
        packed = np.concatenate(
            [np.zeros(N_P), offs, np.asarray(bat.ocv_soc, dtype=np.float64), np.asarray(bat.ocv_V, dtype=np.float64),
             np.asarray(a.efficiency_speed_rpm, dtype=np.float64), np.asarray(a.efficiency, dtype=np.float64)]
        )
        v["VIVC"] = v["VEVO"] = 0.0
        for i, name in enumerate(_PNAMES):
            packed[i] = float(v[name])
        lam = e.rod_length_m / e.crank_radius_m
        packed[P_VIVC] = cylinder_volume(packed[P_IVC], packed[P_VCL], packed[P_CCOM], lam)
        packed[P_VEVO] = cylinder_volume(packed[P_EVO], packed[P_VCL], packed[P_CCOM], lam)
        self.packed = packed
        self.p, self.offsets, self.ocv_soc, self.ocv_V, self.eff_n, self.eff = unpack_params(packed, e.cylinders)


# ----------------------------------------------------------------------------- packed work array
# Plant keeps its state in one float64 work array: x | u | aux | out | sensor values | noise index
# | noise block | integrator scratch (see work_layout); x, u, aux and out are views into it.
N_SENS = 11  # sensor_vector_into: the 9 sensor values, t [s], pinion engaged (1.0 / 0.0)
NOISE_ROWS = 512  # noise drawn in blocks of 512 periods
N_NOISE = 7


@njit(cache=True, error_model="numpy")
def unpack_params(packed: np.ndarray, ncyl: int) -> tuple:
    """Views (p, offsets, ocv_soc, ocv_V, eff_n, eff) of the packed parameter array of CoreArrays."""
    n_ocv = int(packed[P_NOCV])
    n_eff = int(packed[P_NEFF])
    i0 = N_P + ncyl
    i1 = i0 + n_ocv
    i2 = i1 + n_ocv
    i3 = i2 + n_eff
    return packed[:N_P], packed[N_P:i0], packed[i0:i1], packed[i1:i2], packed[i2:i3], packed[i3 : i3 + n_eff]


@njit(cache=True, error_model="numpy")
def work_layout(ncyl: int) -> tuple:
    """Offsets (u, aux, out, sensors, noise index, noise block, scratch, total size) in the work array; x at 0."""
    nx = N_FIXED + ncyl
    o_u = nx
    o_aux = o_u + N_U
    o_out = o_aux + N_AUX
    o_sens = o_out + N_OUT
    o_ni = o_sens + N_SENS
    o_noise = o_ni + 1
    o_scr = o_noise + NOISE_ROWS * N_NOISE
    return o_u, o_aux, o_out, o_sens, o_ni, o_noise, o_scr, o_scr + 6 * nx + 3


@njit(cache=True, error_model="numpy", _nrt=False)
def cycle_position(theta: float, offset: float) -> float:
    """A cylinder's position in its own 720 deg cycle, in [-2 pi, 2 pi), 0 = its firing TDC."""
    y = theta - offset + TWO_PI
    return y - FOUR_PI * math.floor(y * INV_FOUR_PI) - TWO_PI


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
    the sub-steps and RK stages from :func:`sincos_shifted` (see :func:`_rhs_at`).
    """
    ncyl = offs.shape[0]
    theta = x[X_THETA]
    w = x[X_OMEGA]
    pamb = p[P_PAMB]
    r = p[P_RCR]
    lrod = p[P_LROD]
    lam = lrod / r
    apis = p[P_APIS]
    vcl = p[P_VCL]
    ccom = p[P_CCOM]
    gam = p[P_GAMMA]
    t_cool = x[X_T_COOL]
    t_amb = u[U_T_AMB]

    # --- cylinders: eq. (11)-(16), (19)-(35)
    tau_ind = 0.0
    sum_pg = 0.0
    j_rec = 0.0
    rec_w2 = 0.0
    q_in_total = 0.0
    mrec = p[P_MREC]
    vd = vcl * (ccom - 1.0)
    woschni_k = p[P_WOSK]  # 129.8 D^-0.2 of eq. (33), precomputed (a pow per evaluation otherwise)
    pi_bore = math.pi * p[P_BORE]
    hl = p[P_HL] > 0.5
    sn2_prev = -1.0
    sq = 1.0
    isq = 1.0
    iqsq = 1.0
    for c in range(ncyl):
        # fused crank-slider kinematics (the same formulas as plant_sim.engine): sin/cos of the
        # cylinder's angle from those of cylinder 1 and the constant phase offset
        sn = s0 * cyl[c, C_COFF] - c0 * cyl[c, C_SOFF]
        cs = c0 * cyl[c, C_COFF] + s0 * cyl[c, C_SOFF]
        sn2 = sn * sn
        if sn2 != sn2_prev:  # cylinders 180 deg apart share sin^2: one root and reciprocals for both
            q = lam * lam - sn2
            sq = math.sqrt(q)
            isq = 1.0 / sq
            iqsq = isq / q
            sn2_prev = sn2
        s2 = 2.0 * sn * cs
        lev = sn + 0.5 * s2 * isq  # lever of eq. (11), (14)
        dxdth = r * lev  # dx_pis/dtheta, from eq. (16)
        d2x = r * (cs + (cs * cs - sn2) * isq + 0.5 * s2 * sn * cs * iqsq)
        j_rec += mrec * dxdth * dxdth  # eq. (15): the theta-ddot part of the inertia force
        rec_w2 += mrec * dxdth * d2x * w * w  # eq. (15): the theta-dot^2 part
        if cyl[c, C_CLOSED] > 0.5:
            pc = x[X_P0 + c]
            tau_ind += (pc - pamb) * apis * dxdth  # eq. (11)
            if pc > pamb:
                sum_pg += pc - pamb
            xpis = r * (1.0 - cs) + lrod - r * sq  # eq. (16)
            v = vcl + apis * xpis  # eq. (13) (= Vcyl0 + Apis x_pis)
            dv = apis * dxdth * w
            dq = 0.0
            if cyl[c, C_BURN] > 0.5:
                ph = cycle_position(theta, offs[c])
                # eq. (29), the double Wiebe of combustion.double_wiebe_rate: kp x premixed +
                # (1 - kp) x diffusion rate, a phase skipped once burnt out (its rate is 0 there)
                xb = 0.0
                if ph < cyl[c, C_TH0P] + p[P_WENDP]:
                    xb += cyl[c, C_KP] * wiebe_rate(ph, cyl[c, C_TH0P], p[P_WDP], p[P_WAP], p[P_WMP])
                if ph < cyl[c, C_TH0D] + p[P_WENDD]:
                    xb += (1.0 - cyl[c, C_KP]) * wiebe_rate(ph, cyl[c, C_TH0D], p[P_WDD], p[P_WAD], p[P_WMD])
                qin = cyl[c, C_MF] * p[P_LHV] * p[P_ETAC] * xb * w  # eq. (28), per second
                dq += qin
                q_in_total += qin
            if hl:
                tg = pc * v / (cyl[c, C_MTRAP] * p[P_RGAS])  # eq. (21)
                up = p[P_STROKE] * abs(w) / math.pi  # eq. (35)
                ug = p[P_WC1] * up  # eq. (34); the combustion term only while burning (Woschni: cg = 0 in compression)
                if cyl[c, C_BURN] > 0.5:
                    pmot = cyl[c, C_PREF] * (cyl[c, C_VREF] / v) ** gam  # P* from eq. (12)
                    ug += p[P_WC2] * vd * cyl[c, C_TREF] / (cyl[c, C_PREF] * cyl[c, C_VREF]) * (pc - pmot)
                if ug > 0.0:
                    hg = woschni_k * math.exp(0.8 * math.log(pc * 1e-5 * ug) - 0.546 * math.log(tg))  # eq. (33)
                    ag = 2.0 * apis + pi_bore * (xpis + vcl / apis)
                    tw = t_cool + 273.15 + p[P_TWRISE]
                    dq -= ag * hg * (tg - tw)  # eq. (32), per second
            dx[X_P0 + c] = -gam * pc / v * dv + (gam - 1.0) / v * dq  # eq. (27)
        else:
            dx[X_P0 + c] = 0.0

    # --- friction, eq. (17)-(18); the pumps' drag (tau_L >= 0) opposes motion like friction
    k1, k2, k3 = friction_coefficients(t_cool, p)
    tau_load = u[U_LOAD]
    tau_fr = friction_torque(sum_pg, w, p[P_KFR0], k1, k2, k3, p[P_FEPS]) + tau_load * smooth_sign(w, p[P_FEPS])
    tau_static = p[P_SFAC] * (k1 + tau_load) + p[P_KFR0] * sum_pg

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
    tau_ess = x[X_TAU_ESS]
    rch = charge_resistance(rb, soc, p[P_RCHG])
    v_bus = ocv - rb * i_fixed
    i_ess = 0.0
    i_alt = 0.0
    solved = False
    if not battery_mode:
        # closed form for the usual cranking case: alternator at full field (bus below Vref - band)
        # and the battery discharging; the DC power P(tau) meets V = V1 - R P / V
        w_pos = max(ws, 0.0)
        tau_req = min(x[X_TAU_ESS], p[P_ETMAX])
        if w_pos > 1.0:
            tau_req = min(tau_req, p[P_EPMAX] / w_pos)
        if w_pos >= p[P_ENMAX]:
            tau_req = 0.0
        tau_req = max(tau_req, 0.0)
        v1 = ocv - rb * (i_fixed - i_amax)
        pm = tau_req * ws + p[P_ERW] * (tau_req / p[P_EKT]) ** 2
        if pm >= 0.0:
            p_req = pm / p[P_EETA]
            disc = v1 * v1 - 4.0 * rb * p_req
            if disc >= 0.0:
                v_u = 0.5 * (v1 + math.sqrt(disc))
                i_u = p_req / max(v_u, 1.0)
                if i_u <= p[P_EILIM]:
                    v_try, i_try, t_try = v_u, i_u, tau_req
                else:  # the inverter's DC current limit binds
                    v_try = v1 - rb * p[P_EILIM]
                    i_try = p[P_EILIM]
                    t_try = min(
                        tau_req,
                        ess_torque_target(1e9, ws, v_try, p[P_ETMAX], p[P_EPMAX], p[P_EILIM], p[P_EKT], p[P_ERW], p[P_EETA], 1e9),
                    )
                alt_saturated = i_amax <= 0.0 or v_try <= u[U_VREF] - p[P_ABAND]
                if alt_saturated and i_fixed + i_try - i_amax >= 0.0:
                    v_bus, i_ess, i_alt, tau_ess = v_try, i_try, i_amax, t_try
                    solved = True
    for _ in range(0 if solved else 4):  # general case: fixed-point iteration regulator <-> ESS power
        p_ess = 0.0
        if not battery_mode:
            # the inverter limits its DC current instantly; the torque lag acts below that limit
            tau_ess = min(
                x[X_TAU_ESS],
                ess_torque_target(1e9, ws, v_bus, p[P_ETMAX], p[P_EPMAX], p[P_EILIM], p[P_EKT], p[P_ERW], p[P_EETA], 1e9),
            )
            pm = tau_ess * ws
            ploss = p[P_ERW] * (tau_ess / p[P_EKT]) ** 2
            p_ess = (pm + ploss) / p[P_EETA] if pm + ploss >= 0.0 else (pm + ploss) * p[P_EETA]
        i_ess = p_ess / max(v_bus, 1.0)
        v_prev = v_bus
        v_bus, i_alt = bus_solve(ocv, rb, rch, i_fixed + i_ess, i_amax, u[U_VREF], p[P_ABAND])
        if battery_mode or abs(v_bus - v_prev) < 1e-9:
            break
    i_bat = i_fixed + i_ess - i_alt  # eq. (39), discharge positive
    dx[X_SOC] = soc_rate(i_bat, p[P_QBAT])  # eq. (40)
    if soc <= p[P_SOCMIN] and dx[X_SOC] < 0.0:
        dx[X_SOC] = 0.0

    # starter motor torque and its own dynamics
    if battery_mode:
        js = p[P_JS]
        tau_s = p[P_KT] * i_s  # eq. (38)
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
    open_frac = min(max((t_cool - p[P_THOPEN]) / p[P_THBAND], 0.0), 1.0)
    ua = p[P_THUA] + open_frac * p[P_THRAD]
    dx[X_T_COOL] = (p[P_THFRAC] * q_in_total - ua * (t_cool - t_amb)) / p[P_THC]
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


@njit(cache=True, error_model="numpy", _nrt=False)
def close_cylinder(c: int, ph: float, x: np.ndarray, u: np.ndarray, p: np.ndarray, cyl: np.ndarray, at_angle: float) -> None:
    """Valves close at cycle position ``at_angle`` with the intake charge; compress it to ``ph``."""
    v_ref = cylinder_volume(at_angle, p[P_VCL], p[P_CCOM], p[P_LROD] / p[P_RCR])
    _close_cylinder_v(c, ph, x, u, p, cyl, v_ref)


@njit(cache=True, error_model="numpy", _nrt=False)
def _close_cylinder_v(c: int, ph: float, x: np.ndarray, u: np.ndarray, p: np.ndarray, cyl: np.ndarray, v_ref: float) -> None:
    """:func:`close_cylinder` with the volume at closing given (handle_events: the constants P_VIVC, P_VEVO).

    (With the volume computed inside, LLVM hoisted that loop-invariant, side-effect-free
    sin/cos out of the event branches into every call of handle_events.)
    """
    lam = p[P_LROD] / p[P_RCR]
    t_ref = u[U_T_AMB] + 273.15 + p[P_TRISE]
    p_ref = p[P_PAMB]
    cyl[c, C_CLOSED] = 1.0
    cyl[c, C_PREF] = p_ref
    cyl[c, C_VREF] = v_ref
    cyl[c, C_TREF] = t_ref
    cyl[c, C_MTRAP] = p_ref * v_ref / (p[P_RGAS] * t_ref)  # eq. (21)
    cyl[c, C_BURN] = 0.0
    cyl[c, C_PMAX] = p_ref
    v = cylinder_volume(ph, p[P_VCL], p[P_CCOM], lam)
    x[X_P0 + c] = polytropic_pressure(p_ref, v_ref, v, p[P_GAMMA])  # eq. (12), rest of the sub-step


@njit(cache=True, error_model="numpy", _nrt=False)
def open_cylinder(c: int, x: np.ndarray, p: np.ndarray, cyl: np.ndarray) -> None:
    """Exhaust valve opens: cylinder at ambient pressure until the next IVC."""
    cyl[c, C_CLOSED] = 0.0
    cyl[c, C_BURN] = 0.0
    cyl[c, C_PMAX_LAST] = cyl[c, C_PMAX]
    x[X_P0 + c] = p[P_PAMB]


@njit(cache=True, error_model="numpy", _nrt=False)
def _crossed(th_old: float, th_new: float, ref: float) -> int:
    """+1 if the angle ref (mod 4 pi) was passed forwards, -1 backwards, 0 if not."""
    k_old = math.floor((th_old - ref) * INV_FOUR_PI)
    k_new = math.floor((th_new - ref) * INV_FOUR_PI)
    if k_new > k_old:
        return 1
    if k_new < k_old:
        return -1
    return 0


@njit(cache=True, error_model="numpy")
def _snap_unit(v: float) -> float:
    """sin/cos of a phase offset, rounding-level residues snapped to 0 and +-1 (sin(pi) = 1.2e-16).

    Cylinders 180 deg apart then have bit-identical sin^2 of their angle, and :func:`rhs_sc`
    computes the square root of the crank-slider kinematics once for them.
    """
    if abs(v) < 1e-12:
        return 0.0
    if abs(abs(v) - 1.0) < 1e-12:
        return math.copysign(1.0, v)
    return v


@njit(cache=True, error_model="numpy")
def init_cylinders(x: np.ndarray, u: np.ndarray, p: np.ndarray, offs: np.ndarray, cyl: np.ndarray, running: bool) -> None:
    """Set valve modes from the angle; closed cylinders hold the charge they trapped.

    At rest the trapped charge has leaked to ambient pressure at the present
    volume; when running it was trapped at IVC and compressed/expanded since.
    """
    lam = p[P_LROD] / p[P_RCR]
    for c in range(offs.shape[0]):
        ph = cycle_position(x[X_THETA], offs[c])
        cyl[c, C_SOFF] = _snap_unit(math.sin(offs[c]))
        cyl[c, C_COFF] = _snap_unit(math.cos(offs[c]))
        cyl[c, C_PMAX_LAST] = p[P_PAMB]
        if p[P_IVC] <= ph <= p[P_EVO]:
            if running:
                close_cylinder(c, ph, x, u, p, cyl, p[P_IVC])
            else:
                close_cylinder(c, ph, x, u, p, cyl, ph)
        else:
            cyl[c, C_CLOSED] = 0.0
            cyl[c, C_BURN] = 0.0
            x[X_P0 + c] = p[P_PAMB]
            cyl[c, C_PMAX] = p[P_PAMB]
    _ = lam


@njit(cache=True, error_model="numpy", _nrt=False)
def handle_events(
    x_old: np.ndarray,
    x: np.ndarray,
    u: np.ndarray,
    p: np.ndarray,
    offs: np.ndarray,
    aux: np.ndarray,
    cyl: np.ndarray,
    out: np.ndarray,
    h: float,
) -> bool:
    """Discrete mode changes between two sub-steps (state ``x_old`` -> ``x``, step ``h``).

    Returns True when a mode or a state changed, i.e. the derivatives must be re-evaluated.
    """
    changed = False
    th0 = x_old[X_THETA]
    th1 = x[X_THETA]
    ivc = p[P_IVC]
    evo = p[P_EVO]
    soi = p[P_SOI]
    for c in range(offs.shape[0]):
        off = offs[c]
        ph = cycle_position(th1, off)
        if cyl[c, C_CLOSED] > 0.5 and x[X_P0 + c] > cyl[c, C_PMAX]:
            cyl[c, C_PMAX] = x[X_P0 + c]
        s_evo = _crossed(th0, th1, off + evo)
        s_ivc = _crossed(th0, th1, off + ivc)
        if s_evo == 1 or s_ivc == -1:
            open_cylinder(c, x, p, cyl)
            changed = True
        if s_ivc == 1:
            _close_cylinder_v(c, ph, x, u, p, cyl, p[P_VIVC])
            changed = True
        elif s_evo == -1:  # rocked back through EVO: trapped at ambient there
            _close_cylinder_v(c, ph, x, u, p, cyl, p[P_VEVO])
            changed = True
        # start of injection: latch fuel, ignition delay (31) and premixed fraction (30)
        if _crossed(th0, th1, off + soi) == 1 and cyl[c, C_CLOSED] > 0.5 and u[U_INJ] > 0.5 and u[U_FUEL] > 0.0:
            mf = min(u[U_FUEL], p[P_MFMAX])
            lam = p[P_LROD] / p[P_RCR]
            v = cylinder_volume(ph, p[P_VCL], p[P_CCOM], lam)
            pc = x[X_P0 + c]
            tg = pc * v / (cyl[c, C_MTRAP] * p[P_RGAS])
            phi = mf * p[P_AFR] / cyl[c, C_MTRAP]
            tau_ms = ignition_delay_ms(phi, pc * 1e-5, tg)
            w = max(x[X_OMEGA], 1e-3)
            th0p = soi + tau_ms * 1e-3 * w
            cyl[c, C_BURN] = 1.0
            cyl[c, C_MF] = mf
            cyl[c, C_PHI] = phi
            cyl[c, C_TIGN] = tau_ms
            cyl[c, C_TH0P] = th0p
            cyl[c, C_TH0D] = th0p + p[P_WOFF]
            cyl[c, C_KP] = watson_premixed_fraction(phi, tau_ms, p[P_WATA], p[P_WATB], p[P_WATC])
            x[X_FUEL] += mf
            changed = True

    # --- gear: pinion meshing and over-running clutch, eq. (8)-(9)
    rg = p[P_RG]
    battery_mode = u[U_MODE] < 0.5
    js = p[P_JS] if battery_mode else p[P_JESS]
    if u[U_SOLENOID] > 0.5:
        if aux[A_PINION] == PINION_OUT:
            aux[A_PINION] = PINION_MESHING
            aux[A_MESH_TIMER] = 0.0
            changed = True
        elif aux[A_PINION] == PINION_MESHING:
            aux[A_MESH_TIMER] += h
            if aux[A_MESH_TIMER] >= p[P_MESHDELAY]:
                aux[A_PINION] = PINION_ENGAGED
                aux[A_LOCKED] = 0.0
                aux[A_MESH_T] = aux[A_T]
                changed = True
    elif aux[A_PINION] != PINION_OUT:
        aux[A_PINION] = PINION_OUT
        aux[A_LOCKED] = 0.0
        changed = True
    if aux[A_PINION] != PINION_ENGAGED or not battery_mode or u[U_SOLENOID] < 0.5:
        if battery_mode and x[X_I_S] != 0.0:
            x[X_I_S] = 0.0  # main contact open
            changed = True
    if aux[A_PINION] == PINION_ENGAGED:
        ws = x[X_OMEGA_S]
        w_sat = p[P_SSAT] if battery_mode else p[P_ENMAX]  # omega_S_sat of eq. (9) for the fitted motor
        if aux[A_LOCKED] > 0.5:
            if clutch_frees(out[O_TAU_CLUTCH], ws, w_sat):
                aux[A_LOCKED] = 0.0
                changed = True
        elif clutch_locks(ws, x[X_OMEGA], rg, p[P_LOCKTOL], w_sat):
            changed = True
            j_e = p[P_J1] + _recip_inertia(x[X_THETA], p, offs)
            w_new = locking_speed(x[X_OMEGA], j_e, ws, js, rg)
            if aux[A_STUCK] > 0.5:
                if ws > p[P_LOCKTOL]:
                    aux[A_STUCK] = 0.0  # the meshing impulse of a spinning pinion breaks static friction
                else:
                    w_new = 0.0
            x[X_OMEGA] = w_new
            x[X_OMEGA_S] = rg * w_new
            aux[A_LOCKED] = 1.0

    # --- engine stick / breakaway at rest
    if aux[A_STUCK] < 0.5:
        crossed_zero = (x_old[X_OMEGA] > 0.0 and x[X_OMEGA] <= 0.0) or (x_old[X_OMEGA] < 0.0 and x[X_OMEGA] >= 0.0)
        creeping = abs(x[X_OMEGA]) < 0.5 * p[P_FEPS]  # inside the regularisation band: would creep
        if (crossed_zero or creeping) and abs(out[O_TAU_DRIVE]) <= out[O_TAU_STATIC]:
            aux[A_STUCK] = 1.0
            x[X_OMEGA] = 0.0
            changed = True
            if aux[A_LOCKED] > 0.5:
                x[X_OMEGA_S] = 0.0

    # --- thermal limits and SoC clip
    if x[X_SOC] > 1.0:
        x[X_SOC] = 1.0

    # --- 60-2 tooth wheel: edges at TOOTH0 + k * pitch, teeth k >= n - missing absent
    pitch = TWO_PI / p[P_TOOTHN]
    n0 = math.floor((th0 - p[P_TOOTH0]) / pitch)
    n1 = math.floor((th1 - p[P_TOOTH0]) / pitch)
    if n1 != n0:
        n_edge = n1 if n1 > n0 else n0  # edge crossed (forwards: n1, backwards: n0)
        k = n_edge % int(p[P_TOOTHN])
        if k < int(p[P_TOOTHN]) - int(p[P_TOOTHMISS]):
            th_edge = p[P_TOOTH0] + n_edge * pitch
            frac = (th_edge - th0) / (th1 - th0) if th1 != th0 else 1.0
            t_edge = aux[A_T] - h + frac * h
            if aux[A_EDGES] > 0 and n_edge - aux[A_EDGE_N] == 1 + p[P_TOOTHMISS] and k == 0:
                aux[A_SYNC] = 1.0
            aux[A_PREV_T] = aux[A_EDGE_T]
            aux[A_PREV_N] = aux[A_EDGE_N]
            aux[A_EDGE_T] = t_edge
            aux[A_EDGE_N] = n_edge
            aux[A_EDGES] += 1
    return changed


@njit(cache=True, error_model="numpy", _nrt=False)
def _recip_inertia(theta: float, p: np.ndarray, offs: np.ndarray) -> float:
    j = 0.0
    for c in range(offs.shape[0]):
        ph = cycle_position(theta, offs[c])
        d = p[P_RCR] * crank_lever(ph, p[P_LROD] / p[P_RCR])
        j += p[P_MREC] * d * d
    return j


@njit(cache=True, error_model="numpy", _nrt=False)
def _check_breakaway(x: np.ndarray, aux: np.ndarray, out: np.ndarray) -> bool:
    if aux[A_STUCK] > 0.5 and abs(out[O_TAU_DRIVE]) > out[O_TAU_STATIC]:
        aux[A_STUCK] = 0.0
        return True
    return False


@njit(cache=True, error_model="numpy", _nrt=False)
def _angle_event_fraction(th0: float, th1: float, p: np.ndarray, offs: np.ndarray, inj: bool) -> float:
    """Fraction of the sub-step th0 -> th1 at which the first EVO or SOI is crossed (2.0: none)."""
    if th1 == th0:
        return 2.0
    best = 2.0
    for c in range(offs.shape[0]):
        # IVC needs no split: close_cylinder compresses the trapped charge to the sub-step end
        # in closed form (exact without heat loss); EVO and SOI change the work and the burn
        for k in range(2):
            if k == 0:
                ref = offs[c] + p[P_EVO]
            else:
                if not inj:
                    continue
                ref = offs[c] + p[P_SOI]
            if _crossed(th0, th1, ref) != 0:
                # the crossed angle ref + 4 pi k nearest inside [th0, th1]
                lo = min(th0, th1)
                kk = math.ceil((lo - ref) * INV_FOUR_PI)
                th_e = ref + kk * FOUR_PI
                f = (th_e - th0) / (th1 - th0)
                if 0.0 <= f < best:
                    best = f
    return best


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
    """:func:`rhs` at a sub-step start, keeping sin and cos of its crank angle in ``sc`` for the stages.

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
    _advance(x, u, p, offs, ocv_x, ocv_y, eff_x, eff_y, aux, cyl, out, dt, np.empty(6 * x.shape[0] + 3))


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
) -> None:
    """:func:`advance` with the stage vectors in ``scratch`` (length 6 n + 3; no allocation per period)."""
    n = x.shape[0]
    k1 = scratch[:n]
    k2 = scratch[n : 2 * n]
    k3 = scratch[2 * n : 3 * n]
    k4 = scratch[3 * n : 4 * n]
    xt = scratch[4 * n : 5 * n]
    x_old = scratch[5 * n : 6 * n]
    sc = scratch[6 * n : 6 * n + 3]  # sin, cos of the crank angle at the sub-step start, that angle
    _anchor_sincos(x[X_THETA], sc)  # directly once per period (see _rhs_at)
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
    k = 0
    while k < nsub:
        if k > 0:  # long periods: sin and cos directly again every SC_ANCHOR sub-steps
            _anchor_sincos(x[X_THETA], sc)
        for _ in range(min(SC_ANCHOR, nsub - k)):
            if _check_breakaway(x, aux, out):
                _rhs_at(x, u, p, offs, ocv_x, ocv_y, eff_x, eff_y, aux, cyl, k1, out, sc)
            for i in range(n):
                x_old[i] = x[i]
            _rk_step(x, u, p, offs, ocv_x, ocv_y, eff_x, eff_y, aux, cyl, out, h, order, k1, k2, k3, k4, xt, sc)
            # an angle event (EVO, SOI) inside the sub-step: redo it in two parts split at the
            # event (its fraction from linear interpolation of the angle), so that the valve opens
            # or the fuel is latched at the event angle, not up to one sub-step late
            f = _angle_event_fraction(x_old[X_THETA], x[X_THETA], p, offs, u[U_INJ] > 0.5)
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


@njit(cache=True, error_model="numpy")
def sensor_vector(x: np.ndarray, aux: np.ndarray, out: np.ndarray, p: np.ndarray, timeout: float, z: np.ndarray, mean_mode: bool) -> np.ndarray:
    """Sensor values as the bus sees them (before packing into SensorReadings).

    ``[crank_angle_deg, engine_speed_rpm, starter_current_A, starter_speed_rpm,
    battery_voltage_V, battery_current_A, alternator_current_A, coolant_temp_C,
    fuel_used_g]``; ``z`` is this period's noise (already scaled by sigma).
    Crank angle: the last real tooth edge of the 60-2 wheel (0-720 deg with cam
    phase, NaN before the gap was seen); speed: tooth pitch over the last
    tooth period, bounded by the time since the last edge (so it decays when the
    engine stops) and 0 after ``timeout``.
    """
    r = np.empty(N_SENS)
    sensor_vector_into(x, aux, out, p, timeout, z, mean_mode, r)
    return r[:9]


@njit(cache=True, error_model="numpy")
def sensor_vector_into(
    x: np.ndarray, aux: np.ndarray, out: np.ndarray, p: np.ndarray, timeout: float, z: np.ndarray, mean_mode: bool, r: np.ndarray
) -> None:
    """:func:`sensor_vector` written into ``r`` (length N_SENS): the 9 values, then t [s] and pinion engaged."""
    rpm = 30.0 / math.pi
    t = aux[A_T]
    ntooth = int(p[P_TOOTHN])
    nmiss = int(p[P_TOOTHMISS])
    pitch_deg = 360.0 / ntooth
    tooth0_deg = p[P_TOOTH0] * 180.0 / math.pi
    if mean_mode:
        r[0] = (x[X_THETA] * 180.0 / math.pi) % 720.0 if aux[A_SYNC] > 0.5 else np.nan
        r[1] = max(abs(x[X_OMEGA]) * rpm + z[0], 0.0)
    else:
        r[0] = (tooth0_deg + aux[A_EDGE_N] * pitch_deg) % 720.0 if aux[A_SYNC] > 0.5 else np.nan
        speed = 0.0
        if aux[A_EDGES] >= 2:
            since = t - aux[A_EDGE_T]
            if since <= timeout:
                dn = max(abs(aux[A_EDGE_N] - aux[A_PREV_N]), 1.0)
                k = int(aux[A_EDGE_N]) % ntooth
                dn_next = 1.0 + nmiss if k == ntooth - nmiss - 1 else 1.0  # 3 pitches across the gap
                per_pitch = max((aux[A_EDGE_T] - aux[A_PREV_T]) / dn, since / dn_next, 1e-9)
                speed = max(pitch_deg / 6.0 / per_pitch + z[0], 0.0)  # deg/s / 6 = rpm
        r[1] = speed
    if r[0] >= 720.0:  # float rounding of a tiny negative angle modulo 720
        r[0] -= 720.0
    r[2] = out[O_I_START] + z[1]
    r[3] = x[X_OMEGA_S] * rpm + z[2]
    r[4] = out[O_V_BAT] + z[3]
    r[5] = out[O_I_BAT] + z[4]
    r[6] = out[O_I_ALT] + z[5]
    r[7] = x[X_T_COOL] + z[6]
    r[8] = x[X_FUEL] * 1e3
    r[9] = t
    r[10] = 1.0 if aux[A_PINION] == PINION_ENGAGED else 0.0


@njit(cache=True, error_model="numpy")
def advance_packed(w: np.ndarray, packed: np.ndarray, cyl: np.ndarray, dt: float) -> None:
    """One control period on the packed arrays (work array ``w``, see :func:`work_layout`).

    :func:`advance`, then the sensors with the next row of the noise block (its index
    in ``w`` is advanced here) into the sensor slots of ``w``: one compiled call of
    four arguments per period, nothing allocated.
    """
    ncyl = cyl.shape[0]
    nx = N_FIXED + ncyl
    o_u, o_aux, o_out, o_sens, o_ni, o_noise, o_scr, o_end = work_layout(ncyl)
    x = w[:nx]
    u = w[o_u:o_aux]
    aux = w[o_aux:o_out]
    out = w[o_out:o_sens]
    p, offs, ocv_x, ocv_y, eff_x, eff_y = unpack_params(packed, ncyl)
    _advance(x, u, p, offs, ocv_x, ocv_y, eff_x, eff_y, aux, cyl, out, dt, w[o_scr:o_end])
    i = int(w[o_ni])
    if i >= NOISE_ROWS:  # the caller refills the block (numpy's seeded generator) before this
        raise ValueError("noise block exhausted")
    w[o_ni] = i + 1
    z = w[o_noise + N_NOISE * i : o_noise + N_NOISE * (i + 1)]
    sensor_vector_into(x, aux, out, p, p[P_SPDTO], z, False, w[o_sens:o_ni])
