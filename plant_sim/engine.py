"""Engine mechanism sub-models, eq. (10)-(18): pure functions of angle, state and parameters.

All angles in radians, 0 = TDC of the cylinder's compression stroke.  The
functions are numba-compiled (``cache=True``) so the integrator core can call
them; they are equally callable from Python (tests, the inverse model).
"""

from __future__ import annotations

import math

from numba import njit

from plant_sim import _jitcache

_jitcache.invalidate_if_stale()

__all__ = [
    "crank_lever",
    "piston_position",
    "piston_velocity_factor",
    "piston_acceleration_factor",
    "cylinder_volume",
    "cylinder_volume_derivative",
    "indicated_torque",
    "friction_coefficient",
    "friction_torque",
    "polytropic_pressure",
    "smooth_sign",
]


@njit(cache=True, error_model="numpy")
def crank_lever(theta: float, l_over_r: float) -> float:
    """Kinematic lever ``sin t + sin 2t / (2 sqrt((L/R)^2 - sin^2 t))`` of eq. (11) and (14)."""
    s = math.sin(theta)
    return s + math.sin(2.0 * theta) / (2.0 * math.sqrt(l_over_r * l_over_r - s * s))


@njit(cache=True, error_model="numpy")
def piston_position(theta: float, r_crank: float, l_rod: float) -> float:
    """Piston displacement from TDC, eq. (16) [m]."""
    s = math.sin(theta) * r_crank / l_rod
    return r_crank * (1.0 - math.cos(theta)) + l_rod * (1.0 - math.sqrt(1.0 - s * s))


@njit(cache=True, error_model="numpy")
def piston_velocity_factor(theta: float, r_crank: float, l_rod: float) -> float:
    """dx_pis/dtheta = Rcrank * lever(theta) [m/rad], derivative of eq. (16)."""
    return r_crank * crank_lever(theta, l_rod / r_crank)


@njit(cache=True, error_model="numpy")
def piston_acceleration_factor(theta: float, r_crank: float, l_rod: float) -> float:
    """d2x_pis/dtheta2 [m/rad^2], second derivative of eq. (16), for eq. (15)."""
    lam = l_rod / r_crank
    s = math.sin(theta)
    c = math.cos(theta)
    q = lam * lam - s * s
    sq = math.sqrt(q)
    # d/dtheta [ sin2t / (2 sqrt(q)) ] = cos2t / sqrt(q) + sin2t * s c / (2 q^1.5)
    s2 = math.sin(2.0 * theta)
    return r_crank * (c + math.cos(2.0 * theta) / sq + s2 * s * c / (2.0 * q * sq))


@njit(cache=True, error_model="numpy")
def cylinder_volume(theta: float, v_clear: float, c_com: float, l_over_r: float) -> float:
    """Cylinder volume, eq. (13): Vcyl0 at TDC, Vcyl0*Ccom at BDC [m^3]."""
    s = math.sin(theta)
    return v_clear + 0.5 * v_clear * (c_com - 1.0) * (1.0 + l_over_r - math.cos(theta) - math.sqrt(l_over_r * l_over_r - s * s))


@njit(cache=True, error_model="numpy")
def cylinder_volume_derivative(theta: float, v_clear: float, c_com: float, l_over_r: float) -> float:
    """dVcyl/dtheta of eq. (13) [m^3/rad] = 1/2 Vcyl0 (Ccom-1) * lever(theta)."""
    return 0.5 * v_clear * (c_com - 1.0) * crank_lever(theta, l_over_r)


@njit(cache=True, error_model="numpy")
def indicated_torque(p_cyl: float, p_amb: float, a_pis: float, r_crank: float, lever: float) -> float:
    """One cylinder's indicated torque, eq. (11) [N m]."""
    return (p_cyl - p_amb) * a_pis * r_crank * lever


@njit(cache=True, error_model="numpy")
def friction_coefficient(a: float, b: float, temp_C: float) -> float:
    """kfri = afri + bfri * T, eq. (18)."""
    return a + b * temp_C


@njit(cache=True, error_model="numpy")
def smooth_sign(omega: float, eps: float) -> float:
    """sign(omega), linear within +-eps (regularised Coulomb friction)."""
    v = omega / eps
    if v > 1.0:
        return 1.0
    if v < -1.0:
        return -1.0
    return v


@njit(cache=True, error_model="numpy")
def friction_torque(sum_p_gauge: float, omega: float, kfr0: float, kfr1: float, kfr2: float, kfr3: float, eps: float) -> float:
    """Engine friction torque opposing motion, eq. (17) [N m].

    ``kfr0*Pcyl + kfr1 + kfr2*w + kfr3*w^2`` with the Coulomb-like terms (gas
    load and kfr1) and the quadratic term signed with the direction of rotation.
    """
    sg = smooth_sign(omega, eps)
    return (kfr0 * sum_p_gauge + kfr1) * sg + kfr2 * omega + kfr3 * omega * abs(omega)


@njit(cache=True, error_model="numpy")
def polytropic_pressure(p_ref: float, v_ref: float, v: float, gamma: float) -> float:
    """Closed-valve motored pressure without heat loss, the solution of eq. (12)."""
    return p_ref * (v_ref / v) ** gamma
