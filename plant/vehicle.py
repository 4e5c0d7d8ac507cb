"""Vehicle longitudinal load: rolling resistance, aerodynamic drag, grade, brakes, reflected inertia."""

from __future__ import annotations

import math


class Vehicle:
    def __init__(self, prm: dict) -> None:
        self.m = float(prm["mass_kg"])
        self.r = float(prm["wheel_radius_m"])
        self.cda = float(prm["drag_area_m2"])
        self.rho = float(prm["air_density_kg_m3"])
        self.crr = float(prm["rolling_resistance"])
        self.v_roll = float(prm["rolling_resistance_speed_m_s"])
        self.j_wheels = float(prm["wheel_inertia_kg_m2"])
        self.t_brake_max = float(prm["max_brake_torque_nm"])
        self.g = float(prm["gravity_m_s2"])
        self.hold_brake = float(prm["hold_brake"])
        self.hold_max_kmh = float(prm["hold_max_speed_kmh"])
        self._grade_pct, self._theta = 0.0, 0.0  # the last grade and its angle (atan(0) = 0)

    @property
    def inertia(self) -> float:
        """Vehicle mass and wheels reflected to the wheel axis (kg m^2)."""
        return self.m * self.r * self.r + self.j_wheels

    def drag_torque(self, w: float) -> float:
        v = w * self.r
        return 0.5 * self.rho * self.cda * v * abs(v) * self.r

    def _slope(self, grade_pct: float) -> float:
        """The slope's angle (rad) of a grade in %: recomputed only when the grade changes (rarely, and atan is a
        boxed call in compiled code)."""
        if grade_pct != self._grade_pct:
            self._grade_pct, self._theta = grade_pct, math.atan(grade_pct / 100.0)
        return self._theta

    def grade_torque(self, grade_pct: float) -> float:
        theta = self._slope(grade_pct)
        return self.m * self.g * math.sin(theta) * self.r

    def rolling_torque(self, w: float, grade_pct: float) -> float:
        """Rolling resistance (Nm at the wheels, against the motion): crr m g cos(theta) r, signed by the speed
        through tanh(v / v_roll). A tyre resists rolling, not standing: on a grade below crr the car released at
        a standstill rolls back (slowly), where a friction to ground would hold it."""
        theta = self._slope(grade_pct)
        return self.crr * self.m * self.g * math.cos(theta) * self.r * math.tanh(w * self.r / self.v_roll)

    def friction_capacity(self, brake: float) -> float:
        """The brakes: friction to ground, holding or opposing motion (Nm at the wheels)."""
        return self.t_brake_max * brake
