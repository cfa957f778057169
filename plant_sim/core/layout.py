"""Layout of the compiled plant core: state, inputs, modes, outputs, packed parameters, work array.

State, inputs and parameters are flat float64 arrays so that numba can compile one
fixed-step loop (see README "Why numba"); the index constants here name their
slots.  :class:`CoreArrays` packs a :class:`~plant_sim.params.PlantParams` into one
parameter array, :func:`work_layout` places state, inputs, modes, outputs, sensor
slots, noise block and stage vectors in the one work array the Plant passes per
control period.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from plant_sim.combustion import wiebe_burnout, woschni_bore_factor
from plant_sim.engine import cylinder_volume
from plant_sim.params import PlantParams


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
X_P0 = 11  # cylinder pressures start here (cylinder number order 1..n) [Pa]; then the trapped masses [kg]
N_FIXED = 11


def n_state(ncyl: int) -> int:
    """Length of the state vector: the fixed slots, n cylinder pressures, n trapped masses (eq. (27a))."""
    return N_FIXED + 2 * ncyl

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
C_MTRAP = 1  # trapped mass at valve closing [kg] (the mass now is a state, X_P0 + n + c, eq. (27a))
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
    "WOSK NOCV NEFF SPDTO WENDP WENDD VIVC VEVO ALEAK"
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
P_ALEAK = 105  # engine.ring_leak_area_m2, eq. (27a)
assert N_P == 106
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
            "ALEAK": e.ring_leak_area_m2,
            "WOSK": woschni_bore_factor(e.bore_m),  # eq. (33)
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
        # costs time per array argument); the attributes below are views into it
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
    nx = N_FIXED + 2 * ncyl  # n_state
    o_u = nx
    o_aux = o_u + N_U
    o_out = o_aux + N_AUX
    o_sens = o_out + N_OUT
    o_ni = o_sens + N_SENS
    o_noise = o_ni + 1
    o_scr = o_noise + NOISE_ROWS * N_NOISE
    return o_u, o_aux, o_out, o_sens, o_ni, o_noise, o_scr, o_scr + scratch_size(ncyl)


@njit(cache=True, error_model="numpy")
def scratch_size(ncyl: int) -> int:
    """The integrator's scratch: 6 stage vectors of the state, sin/cos/angle, the crank kinematics at rest."""
    return 6 * (N_FIXED + 2 * ncyl) + 3 + 2 * ncyl + 2
