"""Oil temperature as a state, its viscosity, and what both do to the hydraulics.

Temperature: one lump (the oil of the hydraulic circuit), heated by the pump (all hydraulic power it delivers
is throttled to heat in the valves, and its own losses go into the oil too: P = p Q / eta), exchanging heat
with the gearbox case it is mounted on (plant/gearbox_thermal.py) and cooled to the ambient through the
mechatronic's own housing. Backward Euler.

Viscosity over temperature: Walther's equation (ASTM D341), log10(log10(nu + 0.7)) = A - B log10(T [K]),
through the oil's two data-sheet points (40 and 100 degC).

Effects, each a law of the viscosity ratio r = nu(T) / nu(T_ref) at the temperature the hydraulic
parameters are given at:
- orifices: laminar below the critical Reynolds number Re_cr of the jet (Re = u d_h / nu, u = Cd sqrt(2 dp /
  rho)), i.e. below dp_cr = rho/2 (Re_cr nu / (Cd d_h))^2 (plant/hydraulics.py laminar_transition_pa): a cold
  orifice is laminar up to a higher pressure drop (0.3 bar at -20 degC, 3 bar at -40 degC for a 0.3 mm slot);
- leakage through clearances is laminar gap flow: proportional to 1/nu;
- spool damping, the reducing valve's lag and the seals' viscous friction grow with r^n (n given: the
  damping of a solenoid valve is only partly viscous, so n < 1);
- bulk modulus: beta(T) = beta_ref exp(-k (T - T_ref)) (mineral oils lose 0.3-0.5 %/K).
"""

from __future__ import annotations

import math
from typing import Final

KELVIN: Final = 273.15


def walther_constants(nu40: float, nu100: float) -> tuple[float, float]:
    """(A, B) of log10(log10(nu + 0.7)) = A - B log10(T) through two points (mm^2/s at 40 and 100 degC)."""
    y40 = math.log10(math.log10(nu40 + 0.7))
    y100 = math.log10(math.log10(nu100 + 0.7))
    x40, x100 = math.log10(40.0 + KELVIN), math.log10(100.0 + KELVIN)
    b = (y40 - y100) / (x100 - x40)
    return y40 + b * x40, b


def viscosity(temp_c: float, a: float, b: float) -> float:
    """Kinematic viscosity (mm^2/s) at temp_c from Walther's constants."""
    return 10.0 ** (10.0 ** (a - b * math.log10(temp_c + KELVIN))) - 0.7


class Oil:
    def __init__(self, prm: dict, ambient_c: float) -> None:
        self.temp = float(prm["temperature_degc"])  # the start
        self.t_ref = float(prm["reference_degc"])
        self.a, self.b = walther_constants(float(prm["viscosity_40c_mm2_s"]), float(prm["viscosity_100c_mm2_s"]))
        self.nu_ref = viscosity(self.t_ref, self.a, self.b)
        self.beta_coeff = float(prm["bulk_modulus_per_k"])
        self.damping_exponent = float(prm["damping_viscosity_exponent"])
        self.capacity = float(prm["mass_kg"]) * float(prm["specific_heat_j_per_kg_k"])
        self.g_ambient = float(prm["to_ambient_w_per_k"])
        self.g_case = float(prm["to_case_w_per_k"])
        self.pump_efficiency = float(prm["pump_efficiency"])
        self.ambient = ambient_c

    def step(self, h: float, hydraulic_power_w: float, case_c: float) -> float:
        """Advance by h with the hydraulic power the pump delivers (W), next to the gearbox case at case_c;
        returns the heat that went from the oil into the case (W)."""
        heat = hydraulic_power_w / self.pump_efficiency
        g = self.g_ambient + self.g_case
        self.temp = (self.capacity * self.temp + h * (heat + self.g_ambient * self.ambient + self.g_case * case_c)) / (
            self.capacity + h * g
        )
        return self.g_case * (self.temp - case_c)

    def viscosity_m2_s(self) -> float:
        return viscosity(self.temp, self.a, self.b) * 1e-6

    def viscosity_ratio(self) -> float:
        """nu(T) / nu(T_ref)."""
        return viscosity(self.temp, self.a, self.b) / self.nu_ref

    def bulk_modulus_factor(self) -> float:
        return math.exp(-self.beta_coeff * (self.temp - self.t_ref))
