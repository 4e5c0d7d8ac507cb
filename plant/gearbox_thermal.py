"""The gearbox's heat balance: one lump for the case with its gears, shafts, bearings and gear oil.

Heat in: the mesh losses of the engaged gears, the bearing and churning losses of the input shafts with their
idlers, the synchroniser rings' film drag (plant/model.py computes each as a power), the clutch housing's
conduction into the case (plant/thermal.py) and the mechatronic's oil (plant/oil.py). Heat out: convection from
the case to the air, G = G0 + G1 (v / 1 m/s)^0.8 with v the vehicle speed: natural convection at a standstill,
and the underbody airflow's forced convection, whose film coefficient grows with Re^0.8 on a turbulent flat plate
(Incropera and DeWitt, Fundamentals of Heat and Mass Transfer, eq. 7.38). Backward Euler (stable for any step).

The figures (capacity, conductances) are engineering estimates for a 7-speed dry DCT of ~70 kg; the warm-up
they give is in docs/validation.md against what is published for transmissions.
"""

from __future__ import annotations


class GearboxCase:
    def __init__(self, prm: dict, start_c: float, ambient_c: float) -> None:
        self.capacity = float(prm["mass_kg"]) * float(prm["specific_heat_j_per_kg_k"])  # J/K
        self.g_air0 = float(prm["to_air_w_per_k"])
        self.g_air1 = float(prm["to_air_w_per_k_per_speed"])
        self.ambient = ambient_c
        self.temp = start_c
        self.heat_w = 0.0  # the losses of the last step, for the report's heat balance
        self.to_air_w = 0.0

    def conductance_to_air(self, v_m_s: float) -> float:
        """W/K from the case to the air at vehicle speed v (m/s)."""
        v = abs(v_m_s)
        return self.g_air0 + (self.g_air1 * v**0.8 if v > 0.0 else 0.0)

    def step(self, h: float, losses_w: float, inflow_w: float, v_m_s: float) -> None:
        """Advance by h: the gearbox's own losses (W), the heat conducted in from its neighbours this step (W,
        from the clutch housing and the mechatronic's oil), at vehicle speed v (m/s)."""
        g = self.conductance_to_air(v_m_s)
        self.temp = (self.capacity * self.temp + h * (losses_w + inflow_w + g * self.ambient)) / (self.capacity + h * g)
        self.heat_w = losses_w
        self.to_air_w = g * (self.temp - self.ambient)
