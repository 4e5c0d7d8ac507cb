"""Clutch mechanics (section 2.2) and the clutch actuator: cylinder -> levers -> disc spring and cushion -> capacity.

Two levels of detail, as in the paper's library: `HydromechanicalClutch` (cylinder
pressure and piston dynamics, integrated implicitly) and `IdealClutch` (capacity
follows the command through a first-order lag).
"""

from __future__ import annotations

import math

import numpy as np

from .hydraulics import ClutchValve, Orifice, effective_bulk_modulus


class LeverTopFix:
    """Paper's Lever_TopFix: f_b = -f_a (L_ab+L_bc)/L_bc, s_b = s_a L_bc/(L_ab+L_bc)."""

    def __init__(self, l_ab: float, l_bc: float) -> None:
        self.l_ab, self.l_bc = l_ab, l_bc

    def position(self, s_a: float) -> float:
        return s_a * self.l_bc / (self.l_ab + self.l_bc)

    def force(self, f_a: float) -> float:
        return -f_a * (self.l_ab + self.l_bc) / self.l_bc

    @property
    def ratio(self) -> float:
        """Travel ratio s_out/s_in (positive: output moves with the input)."""
        return self.l_bc / (self.l_ab + self.l_bc)


class LeverMiddleFix:
    """Lever with its pivot between input (L_in from the pivot) and output (L_out): the output moves
    the other way, s_b = -s_a L_out/L_in, and f_b = f_a L_in/L_out (flange force convention of the paper)."""

    def __init__(self, l_in: float, l_out: float) -> None:
        self.l_in, self.l_out = l_in, l_out

    def position(self, s_a: float) -> float:
        return -s_a * self.l_out / self.l_in

    def force(self, f_a: float) -> float:
        return f_a * self.l_in / self.l_out

    @property
    def ratio(self) -> float:
        return self.l_out / self.l_in


def lever_chain(prm_lever: dict, clutch_no: int) -> list:
    """Clutch 1: top-fix into middle-fix (paper fig. 5); clutch 2: two top-fix levers."""
    if clutch_no == 1:
        return [
            LeverTopFix(prm_lever["top_l_ab_m"], prm_lever["top_l_bc_m"]),
            LeverMiddleFix(prm_lever["middle_l_in_m"], prm_lever["middle_l_out_m"]),
        ]
    return [
        LeverTopFix(prm_lever["top1_l_ab_m"], prm_lever["top1_l_bc_m"]),
        LeverTopFix(prm_lever["top2_l_ab_m"], prm_lever["top2_l_bc_m"]),
    ]


def chain_ratio(levers: list) -> float:
    """Magnitude of the total travel ratio (plate travel per piston travel)."""
    r = 1.0
    for lever in levers:
        r *= lever.ratio
    return r


def almen_laszlo(s: float, d_out: float, d_in: float, t: float, h: float, e: float, nu: float) -> float:
    """Disc spring force (N) at deflection s (DIN 2092 form, parameters.md)."""
    delta = d_out / d_in
    alpha = (1.0 / math.pi) * ((delta - 1.0) / delta) ** 2 / ((delta + 1.0) / (delta - 1.0) - 2.0 / math.log(delta))
    x = s / t
    ht = h / t
    return 4.0 * e * t**4 / ((1.0 - nu * nu) * alpha * d_out * d_out) * x * ((ht - x) * (ht - x / 2.0) + 1.0)


class ClutchSpring:
    """Force at the pressure plate versus plate travel: disc spring (rises to the touch point, then falls)
    plus the lining cushion after the touch point; the disc spring's friction gives a hysteresis loop."""

    def __init__(self, ds: dict, cl: dict) -> None:
        self.args = (
            ds["outer_diameter_m"],
            ds["inner_diameter_m"],
            ds["thickness_m"],
            ds["cone_height_m"],
            ds["youngs_modulus_pa"],
            ds["poisson_ratio"],
        )
        self.s_pre = float(ds["preload_deflection_m"])
        self.hyst = float(ds["hysteresis"])
        self.s_tp = float(cl["touch_point_m"])
        self.k1 = float(cl["cushion_linear_n_per_m"])
        self.k2 = float(cl["cushion_quadratic_n_per_m2"])
        # Almen-Laszlo is a cubic in the deflection: fit it exactly once (4 points), evaluate by Horner
        pts = [self.s_pre + i * 1e-3 for i in range(4)]
        self.cubic = [float(c) for c in np.polyfit(pts, [almen_laszlo(x, *self.args) for x in pts], 3)]

    def disc(self, s: float) -> float:
        c3, c2, c1, c0 = self.cubic
        x = self.s_pre + s
        return ((c3 * x + c2) * x + c1) * x + c0

    def elastic(self, s: float) -> tuple[float, float]:
        """Plate force without friction and its slope dF/ds, in one evaluation."""
        c3, c2, c1, c0 = self.cubic
        x = self.s_pre + s
        f = ((c3 * x + c2) * x + c1) * x + c0
        k = (3.0 * c3 * x + 2.0 * c2) * x + c1
        d = s - self.s_tp
        if d > 0.0:
            f += self.k1 * d + self.k2 * d * d
            k += self.k1 + 2.0 * self.k2 * d
        return f, k

    def clamp(self, s: float) -> float:
        """Clamp force on the friction surfaces (zero before the touch point)."""
        d = s - self.s_tp
        return self.k1 * d + self.k2 * d * d if d > 0.0 else 0.0

    def force(self, s: float, direction: float) -> float:
        """Plate force; direction in -1..1 (+1 engaging: friction adds, -1 releasing: friction subtracts)."""
        return (self.disc(s) + self.clamp(s)) * (1.0 + self.hyst * direction)

    def slope(self, s: float) -> float:
        return self.elastic(s)[1]


def capacity(clamp_n: float, mu: float, surfaces: float, r_m: float) -> float:
    """Clutch torque capacity T = mu F z r_m (Nm)."""
    return mu * clamp_n * surfaces * r_m


class HydromechanicalClutch:
    """CCV -> cylinder (p, s, v) -> levers -> plate spring and cushion -> capacity.

    The (p, s, v) sub-system is stiff (hydraulic stiffness beta A^2 / V); each
    sub-step is a linearised backward Euler step, solved in closed form.
    """

    def __init__(self, prm: dict, clutch_no: int, orifice: Orifice) -> None:
        cyl, oil, cl = prm["cylinder"], prm["oil"], prm["clutch"]
        self.valve = ClutchValve(prm["clutch_valve"], orifice)
        self.levers = lever_chain(prm[f"lever{clutch_no}"], clutch_no)
        self.r = chain_ratio(self.levers)
        self.spring = ClutchSpring(prm["disc_spring"], cl)
        self.area = float(cyl["area_m2"])
        self.v_dead = float(cyl["dead_volume_m3"])
        self.stroke = float(cyl["stroke_m"])
        self.mass = float(cyl["mass_kg"])
        self.f_c = float(cyl["seal_coulomb_n"])
        self.c_v = float(cyl["seal_viscous_n_s_per_m"])
        self.s_pre = float(cyl["friction_presliding_m"])
        self.c_leak = float(cyl["leakage_m3_per_s_pa"])
        self.beta = float(oil["bulk_modulus_pa"])
        self.air = float(oil["air_fraction"])
        self.mu = 0.3  # kinetic friction of the lining, set by the plant each step (plant/friction.py)
        self.z = float(cl["surfaces"])
        self.r_m = float(cl["mean_radius_m"])
        self.p = 0.0  # cylinder pressure, Pa gauge
        self.s = 0.0  # piston position, m
        self.v = 0.0  # piston velocity, m/s
        # direction of the seal's and the disc spring's friction, -1 (releasing) .. +1 (engaging): a Dahl
        # element, it turns over a piston travel of ~s_pre and holds where it is at rest, so that the
        # hysteresis band holds on a slow ramp and at a standstill (a tanh(v) friction vanishes there)
        self.dahl = 0.0
        self.q_in = 0.0
        self.dq_in_dpred = 0.0

    @property
    def plate_position(self) -> float:
        return self.s * self.r

    @property
    def clamp_force(self) -> float:
        return self.spring.clamp(self.plate_position)

    @property
    def capacity(self) -> float:
        return capacity(self.clamp_force, self.mu, self.z, self.r_m)

    def rhs(
        self, p: float, s: float, v: float, p_red: float, z: float
    ) -> tuple[float, float, float, float, float, float, float, float, float, float, float, float, float, float]:
        """Right-hand side of (p, s, v, z) and the Jacobian entries the implicit step needs."""
        q, dq_dp, q_in, dq_in = self.valve.flow(p_red, p)
        beta = effective_bulk_modulus(p, self.beta, self.air)
        vol = self.v_dead + self.area * s
        q_net = q - self.c_leak * p - self.area * v
        r = self.r
        f_el, k_el = self.spring.elastic(s * r)
        hy = self.spring.hyst
        f_band = r * f_el * hy + self.f_c  # the friction's amplitude: disc spring (at the piston) and seal
        f_load = r * f_el * (1.0 + hy * z)
        k_load = r * r * k_el * (1.0 + hy * z)
        f_fric = self.f_c * z + self.c_v * v
        bv = beta / vol
        m = self.mass
        # Dahl: dz/dt = (v - |v| z) / s_pre; its slope in v, taken on the side of the motion
        f_z = (v - abs(v) * z) / self.s_pre
        a_zv = (1.0 - math.copysign(1.0, v) * z) / self.s_pre
        return (
            bv * q_net,
            v,
            (self.area * p - f_load - f_fric) / m,
            bv * (dq_dp - self.c_leak),
            -bv * self.area / vol * q_net,
            -bv * self.area,
            self.area / m,
            -k_load / m,
            -self.c_v / m,
            q_in,
            dq_in,
            f_z,
            a_zv,
            -f_band / m,
        )

    def step(self, h: float, command: float, p_red: float) -> None:
        self.valve.spool.step(h, command)
        f_p, f_s, f_v, a11, a12, a13, a31, a32, a33, q_in, dq_in, f_z, a_zv, a34 = self.rhs(
            self.p, self.s, self.v, p_red, self.dahl
        )
        if (self.s <= 0.0 and self.v <= 0.0 and f_v <= 0.0) or (self.s >= self.stroke and self.v >= 0.0 and f_v >= 0.0):
            # pressed against an end stop: the piston cannot move, the chamber is a fixed volume (with the piston
            # in the solve, its blocked motion would stand in for the drain flow and hold the pressure up) ...
            p_held = max(0.0, self.p + h * (f_p - a13 * self.v) / (1.0 - h * a11))
            f_held = f_v + a31 * (p_held - self.p)
            if (f_held <= 0.0) if self.s <= 0.0 else (f_held >= 0.0):
                self.p, self.v = p_held, 0.0
                self.q_in, self.dq_in_dpred = q_in, dq_in
                return
            # ... unless the new pressure lifts it off: then the coupled step below
        # the friction direction, backward Euler linearised in v: dz = h (f_z + a_zv dv) / (1 + h |v| / s_pre);
        # put into the velocity equation, it is a force on the piston and a term of its damping
        d_z = 1.0 + h * abs(self.v) / self.s_pre
        f_v += a34 * h * f_z / d_z
        a33 += a34 * h * a_zv / d_z
        # (I - h J) d = h f with ds = h f_s + h dv eliminated: a 2x2 system in (dp, dv).
        m11 = 1.0 - h * a11
        m12 = -h * (a13 + h * a12)
        m21 = -h * a31
        m22 = 1.0 - h * a33 - h * h * a32
        r1 = h * f_p + h * h * a12 * f_s
        r2 = h * f_v + h * h * a32 * f_s
        det = m11 * m22 - m12 * m21
        dp = (r1 * m22 - m12 * r2) / det
        dv = (m11 * r2 - m21 * r1) / det
        self.p = max(0.0, self.p + dp)
        self.dahl = max(-1.0, min(1.0, self.dahl + h * (f_z + a_zv * dv) / d_z))
        self.v += dv
        self.s += h * (f_s + dv)
        if self.s <= 0.0:
            self.s, self.v = 0.0, max(self.v, 0.0)
        elif self.s >= self.stroke:
            self.s, self.v = self.stroke, min(self.v, 0.0)
        self.q_in, self.dq_in_dpred = q_in, dq_in


class IdealClutch:
    """Ideal clutch: capacity follows the command through a first-order lag.

    The command S_CCV in -1..1 is read as a capacity request of max(0, S) times the
    maximum capacity; pressure and position are the static values for that capacity,
    so the same TCU and CAN contract work with either model.
    """

    def __init__(self, prm: dict, clutch_no: int, orifice: Orifice) -> None:
        cl = prm["clutch"]
        self.tau = float(cl["ideal_time_constant_s"])
        self.t_max = float(cl["ideal_max_capacity_nm"])
        self.spring = ClutchSpring(prm["disc_spring"], cl)
        self.r = chain_ratio(lever_chain(prm[f"lever{clutch_no}"], clutch_no))
        self.area = float(prm["cylinder"]["area_m2"])
        self.mu = 0.3  # set by the plant each step: the clamp force that gives the capacity depends on it
        self.z, self.r_m = float(cl["surfaces"]), float(cl["mean_radius_m"])
        self.capacity = 0.0
        self.p = self.s = self.v = 0.0
        self.q_in = self.dq_in_dpred = 0.0

    @property
    def plate_position(self) -> float:
        return self.s * self.r

    def step(self, h: float, command: float, p_red: float) -> None:
        target = max(0.0, command) * self.t_max
        self.capacity += (target - self.capacity) * h / (self.tau + h)
        clamp = self.capacity / (self.mu * self.z * self.r_m)
        # invert the cushion for the plate travel past the touch point
        k1, k2 = self.spring.k1, self.spring.k2
        d = (-k1 + math.sqrt(k1 * k1 + 4 * k2 * clamp)) / (2 * k2) if clamp > 0 else 0.0
        sp = self.spring.s_tp + d if clamp > 0 else self.spring.s_tp * max(0.0, command)
        self.s = sp / self.r
        self.p = self.r * self.spring.force(sp, 0.0) / self.area if clamp > 0 else 0.0
