"""Clutch heat and wear: lumped thermal masses heated by slip power, and the touch point they move.

Three lumps: the friction plate pack of each clutch (pressure plate and its share of the centre plate,
where the slip power goes in) and the clutch housing around both. Each plate conducts to the housing; the
housing is cooled by convection to the ambient air, more when the clutch spins (the rotating parts pump
air through the bell housing): G = G0 + G1 * |w_engine|, and conducts into the gearbox case it is bolted to
(plant/gearbox_thermal.py). Backward Euler per step (unconditionally stable).

The touch point moves with the plate's temperature (thermal expansion closes the air gap: earlier) and with
lining wear (wear opens it: later), wear proportional to the friction energy (a specific wear rate).
"""

from __future__ import annotations


class ClutchThermal:
    def __init__(self, prm: dict, ambient_c: float) -> None:
        self.c_plate = float(prm["plate_mass_kg"]) * float(prm["plate_specific_heat_j_per_kg_k"])
        self.c_housing = float(prm["housing_mass_kg"]) * float(prm["housing_specific_heat_j_per_kg_k"])
        self.g_plate = float(prm["plate_to_housing_w_per_k"])
        self.g_air0 = float(prm["housing_to_air_w_per_k"])
        self.g_air1 = float(prm["housing_to_air_w_per_k_per_rad_s"])
        self.g_case = float(prm["housing_to_case_w_per_k"])
        self.expansion = float(prm["touch_point_expansion_m_per_k"])
        self.t_ref = float(prm["touch_point_reference_degc"])
        self.wear_rate = float(prm["wear_m_per_j"])
        self.ambient = ambient_c
        t0 = float(prm["start_degc"])
        self.plate = [t0, t0]
        self.housing = t0
        self.wear = [float(prm["initial_wear_m"]), float(prm["initial_wear_m"])]

    def step(self, h: float, slip_power_w: tuple[float, float], w_engine: float, case_c: float) -> float:
        """Advance by h with the slip power into each plate (W) and the engine speed (rad/s), the gearbox case at
        case_c; returns the heat conducted from the housing into the case (W)."""
        g_air = self.g_air0 + self.g_air1 * abs(w_engine)
        # the case is one more sink of the housing: its conductance and temperature enter as the air's do
        g_sink = g_air + self.g_case
        t_sink = (g_air * self.ambient + self.g_case * case_c) / g_sink
        # backward Euler, plates first eliminated: T_p' = (C_p T_p + h P + h G T_h') / (C_p + h G)
        cp, gp = self.c_plate, self.g_plate
        a = h * gp / (cp + h * gp)  # dT_p'/dT_h'
        b = [(cp * self.plate[i] + h * slip_power_w[i]) / (cp + h * gp) for i in (0, 1)]
        # housing: C_h (T_h' - T_h) = h [G (T_p1' + T_p2' - 2 T_h') - G_air (T_h' - T_amb)]
        num = self.c_housing * self.housing + h * (gp * (b[0] + b[1]) + g_sink * t_sink)
        den = self.c_housing + h * (gp * (2.0 - 2.0 * a) + g_sink)
        th = num / den
        self.housing = th
        self.plate = [b[0] + a * th, b[1] + a * th]
        for i in (0, 1):
            self.wear[i] = self.wear[i] + self.wear_rate * slip_power_w[i] * h
        return self.g_case * (th - case_c)

    def touch_point_shift(self, clutch: int) -> float:
        """Change of the touch point (m, at the plate) from wear and the plate's temperature; clutch 0 or 1."""
        return self.wear[clutch] - self.expansion * (self.plate[clutch] - self.t_ref)
