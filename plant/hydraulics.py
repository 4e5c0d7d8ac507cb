"""Hydraulic components of section 2.1: oil, orifice, pump and accumulator, reducing valves,
proportional clutch valves with spool dynamics, single-acting clutch cylinder.

Pressures are gauge pressures in Pa. Stiff pressure nodes are advanced with a
linearised backward Euler step (`implicit_node_step`), stable for any step.
"""

from __future__ import annotations

import math


def effective_bulk_modulus(p_pa: float, beta_oil: float, air_fraction: float, p_atm: float = 1e5) -> float:
    """Isothermal oil-air mixture: 1/beta = 1/beta_oil + x0 (p_atm/p_abs) / p_abs (air volume fraction x0 at p_atm)."""
    p_abs = max(p_pa + p_atm, 0.1 * p_atm)
    return beta_oil / (1.0 + air_fraction * (p_atm / p_abs) * beta_oil / p_abs)


class Orifice:
    """q = Cd A sqrt(2/rho) dp / (dp^2 + p_cr^2)^(1/4): turbulent, with a laminar transition near dp = 0."""

    __slots__ = ("k", "p_cr2")

    def __init__(self, cd: float, rho: float, p_cr: float) -> None:
        self.k = cd * math.sqrt(2.0 / rho)
        self.p_cr2 = p_cr * p_cr

    def flow(self, area: float, dp: float) -> tuple[float, float]:
        """Flow (m^3/s) and its derivative with respect to dp."""
        if area <= 0.0:
            return 0.0, 0.0
        s = dp * dp + self.p_cr2
        r = 1.0 / math.sqrt(math.sqrt(s))  # s**-0.25, without pow()
        ka = self.k * area
        return ka * dp * r, ka * r * (0.5 * dp * dp + self.p_cr2) / s


def passage_resistance(length_m: float, diameter_m: float, density: float, nu_m2_s: float) -> float:
    """Hagen-Poiseuille: the laminar pressure drop per flow of a round passage, 128 mu L / (pi d^4) (Pa s/m^3)."""
    return 128.0 * density * nu_m2_s * length_m / (math.pi * diameter_m**4)


def series_flow(k_area: float, r_line: float, dp: float) -> tuple[float, float]:
    """Flow (m^3/s) and d flow / d dp through a turbulent orifice (q = K sqrt(dp), K = Cd A sqrt(2 / rho)) in
    series with a laminar passage (dp = R q): dp = R q + (q / K)^2 solved for q, q = 2 dp / (R + sqrt(R^2 +
    4 |dp| / K^2)). Laminar (q = dp / R) near dp = 0, so no smoothing is needed there; R > 0."""
    if k_area <= 0.0:
        return 0.0, 0.0
    a = abs(dp)
    s = math.sqrt(r_line * r_line + 4.0 * a / (k_area * k_area))
    den = r_line + s
    return 2.0 * dp / den, 2.0 / den * (1.0 - 2.0 * a / (k_area * k_area * s * den))


def laminar_transition_pa(nu_m2_s: float, rho: float, cd: float, d_h: float, re_cr: float) -> float:
    """The pressure drop at which an orifice's jet reaches the critical Reynolds number: Re = u d_h / nu with
    u = Cd sqrt(2 dp / rho) gives dp_cr = rho/2 (Re_cr nu / (Cd d_h))^2 (the Simscape Fluids orifice's form)."""
    u = re_cr * nu_m2_s / (cd * d_h)
    return 0.5 * rho * u * u


def implicit_node_step(p: float, h: float, capacitance: float, flow: float, dflow_dp: float) -> float:
    """One linearised backward Euler step of C dp/dt = q(p); dflow_dp <= 0 keeps it stable for any h."""
    return p + h * flow / (capacitance - h * min(dflow_dp, 0.0))


class Supply:
    """Electric gear pump with a hysteresis switch, accumulator with gas precharge, leakage."""

    def __init__(self, prm: dict, oil: dict) -> None:
        self.q_pump = float(prm["pump_displacement_m3_per_rev"]) * float(prm["pump_speed_rpm"]) / 60.0
        self.loss = float(prm["pump_volumetric_loss_per_pa"])
        self.p_on = float(prm["pump_on_below_pa"])
        self.p_off = float(prm["pump_off_above_pa"])
        self.v_gas = float(prm["accumulator_gas_volume_m3"])
        self.p0_abs = float(prm["accumulator_precharge_pa"]) + float(oil["p_atm_pa"])
        self.p_atm = float(oil["p_atm_pa"])
        self.v_line = float(prm["line_volume_m3"])
        self.c_leak = float(prm["leakage_m3_per_s_pa"])
        self.beta = float(oil["bulk_modulus_pa"])
        self.air = float(oil["air_fraction"])
        self.p = 0.0
        self.pump_on = False

    def switch(self) -> bool:
        """Hysteresis switch: on below p_on, off above p_off, otherwise unchanged."""
        if self.p < self.p_on:
            self.pump_on = True
        elif self.p > self.p_off:
            self.pump_on = False
        return self.pump_on

    def capacitance(self) -> float:
        """dV/dp of the oil stored: line compressibility plus the accumulator above its precharge."""
        c = self.v_line / effective_bulk_modulus(self.p, self.beta, self.air, self.p_atm)
        p_abs = self.p + self.p_atm
        if p_abs > self.p0_abs:
            c += self.v_gas * self.p0_abs / (p_abs * p_abs)  # isothermal gas: V_oil = V0 (1 - p0/p)
        return c

    def step(self, h: float, q_out: float, dq_out_dp: float) -> None:
        pump = self.q_pump * max(0.0, 1.0 - self.loss * self.p) if self.switch() else 0.0
        q = pump - q_out - self.c_leak * self.p
        dq = -dq_out_dp - self.c_leak - (self.q_pump * self.loss if self.pump_on else 0.0)
        self.p = max(0.0, implicit_node_step(self.p, h, self.capacitance(), q, dq))


class ReducingValve:
    """Three-port pressure-reducing valve: supply -> reduced line below the set point, reduced -> tank above.

    The spool opening follows the pressure error through a first-order lag; the reduced
    gallery is a small compressible volume fed by this valve and drained by its consumers.
    """

    def __init__(self, prm: dict, oil: dict, orifice: Orifice) -> None:
        self.p_set = float(prm["set_pressure_pa"])
        self.band = float(prm["proportional_band_pa"])
        self.tau = float(prm["time_constant_s"])
        self.a_in = float(prm["inlet_area_m2"])
        self.a_relief = float(prm["relief_area_m2"])
        self.v_line = float(prm["line_volume_m3"])
        self.c_leak = float(prm["leakage_m3_per_s_pa"])
        self.beta = float(oil["bulk_modulus_pa"])
        self.air = float(oil["air_fraction"])
        self.orifice = orifice
        self.opening = 0.0  # -1 (relief open) .. +1 (inlet open)
        self.p = 0.0
        self.q_in = 0.0
        self.dq_in_dps = 0.0
        self.vented = False  # the half's safety valve: inlet shut, the line (and what it feeds) to tank

    def step(self, h: float, p_supply: float, q_out: float, dq_out_dp: float) -> None:
        target = -1.0 if self.vented else max(-1.0, min(1.0, (self.p_set - self.p) / self.band))
        self.opening += (target - self.opening) * h / (self.tau + h)
        q_in, dq_in = (0.0, 0.0)
        q_rel, dq_rel = (0.0, 0.0)
        if self.opening > 0.0:
            q_in, dq_in = self.orifice.flow(self.a_in * self.opening, p_supply - self.p)
        elif self.opening < 0.0:
            q_rel, dq_rel = self.orifice.flow(-self.a_relief * self.opening, self.p)
        self.q_in, self.dq_in_dps = q_in, dq_in
        q = q_in - q_rel - q_out - self.c_leak * self.p
        dq = -dq_in - dq_rel - dq_out_dp - self.c_leak
        c = self.v_line / effective_bulk_modulus(self.p, self.beta, self.air)
        self.p = max(0.0, implicit_node_step(self.p, h, c, q, dq))


class Spool:
    """Normalised spool of a proportional valve: 2nd-order dynamics with hysteresis, stick-slip friction
    (Karnopp: sticks while the driving force is below breakaway) and a velocity limit."""

    def __init__(self, prm: dict) -> None:
        self.w = 2.0 * math.pi * float(prm["spool_freq_hz"])  # (a float attribute: Any would box every use)
        self.zeta = float(prm["spool_damping"])
        self.vmax = float(prm["spool_velocity_limit_per_s"])
        self.hyst = float(prm["hysteresis"])
        self.f_static = float(prm["static_friction"])
        self.f_coulomb = float(prm["coulomb_friction"])
        self.x = 0.0
        self.v = 0.0
        self.u_mag = 0.0  # solenoid force after the hysteresis (backlash) element
        self.stuck = True
        self.jammed = False  # a fault (plant/faults.py): held where it is whatever the solenoid does

    def step(self, h: float, u: float) -> float:
        if self.jammed:
            return self.x
        half = 0.5 * self.hyst
        if u > self.u_mag + half:
            self.u_mag = u - half
        elif u < self.u_mag - half:
            self.u_mag = u + half
        w2 = self.w * self.w
        drive = w2 * (self.u_mag - self.x)  # spring-centred solenoid force per unit mass
        if self.stuck:
            if abs(drive) <= w2 * self.f_static:
                return self.x
            self.stuck = False
        # backward Euler on the linear part (spring and viscous damping), the Coulomb force explicit: stable for
        # any step and damping (2 zeta w h reaches 3.3 in oil at -40 degC, where an explicit step chatters)
        fric = w2 * self.f_coulomb * math.copysign(1.0, drive if self.v == 0.0 else self.v)
        v_new = (self.v + h * (drive - fric)) / (1.0 + h * (2.0 * self.zeta * self.w + h * w2))
        if self.v != 0.0 and v_new * self.v < 0.0 and abs(drive) <= w2 * self.f_static:
            self.v = 0.0  # velocity reversal with too little force: stick
            self.stuck = True
            return self.x
        self.v = max(-self.vmax, min(self.vmax, v_new))
        self.x += h * self.v
        if self.x > 1.0 or self.x < -1.0:
            self.x = max(-1.0, min(1.0, self.x))
            self.v = 0.0
        return self.x


class ClutchValve:
    """Proportional 3-port clutch control valve: spool position -> P->A / A->T metering areas."""

    def __init__(self, prm: dict, orifice: Orifice) -> None:
        self.spool = Spool(prm)
        self.a_max = float(prm["max_area_m2"])
        self.overlap = float(prm["overlap"])
        self.a_leak_pa = float(prm["leak_area_pa_m2"])
        self.a_leak_at = float(prm["leak_area_at_m2"])
        self.orifice = orifice
        # the channel-plate passages from the reduced gallery to the valve and from the valve to the cylinder:
        # laminar, so their resistance grows with the viscosity (set by the plant for the oil's temperature)
        self.length = float(prm["passage_length_m"])
        self.diameter = float(prm["passage_diameter_m"])
        self.r_line = 0.0

    def areas(self) -> tuple[float, float]:
        """(P->A, A->T) open areas for the current spool position."""
        x, ov = self.spool.x, self.overlap
        span = 1.0 - ov
        a_pa = self.a_max * (x - ov) / span if x > ov else 0.0
        a_at = self.a_max * (-x - ov) / span if x < -ov else 0.0
        return a_pa + self.a_leak_pa, a_at + self.a_leak_at

    def flow(self, p_red: float, p_cyl: float) -> tuple[float, float, float, float]:
        """(net flow into the cylinder, d/dp_cyl, inflow drawn from the reduced line, d inflow/dp_red)."""
        a_pa, a_at = self.areas()
        if self.r_line > 0.0:
            k = self.orifice.k
            q_in, dq_in = series_flow(k * a_pa, self.r_line, p_red - p_cyl)
            q_out, dq_out = series_flow(k * a_at, self.r_line, p_cyl)
        else:
            q_in, dq_in = self.orifice.flow(a_pa, p_red - p_cyl)
            q_out, dq_out = self.orifice.flow(a_at, p_cyl)
        return q_in - q_out, -dq_in - dq_out, q_in, dq_in
