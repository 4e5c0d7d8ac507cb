"""Gear actuators: four hydraulic shift rails with synchronisers, detents and the shaft interlock.

Rail positions in metres; negative moves towards the first gear of the pair.
Rails 0, 1 (1/3, 5/7) sit on input shaft 1; rails 2, 3 (2/4, 6/R) on shaft 2.
"""

from __future__ import annotations

import math
from typing import Final

RAIL_GEARS = (("1", "3"), ("5", "7"), ("2", "4"), ("6", "R"))
RAIL_SHAFT: Final = (1, 1, 2, 2)


class ShiftRail:
    def __init__(self, prm: dict, gears: tuple[str, str]) -> None:
        self.gears = gears
        self.area = float(prm["area_m2"])
        self.v_max = float(prm["max_speed_m_per_s"])
        self.deadband = float(prm["deadband"])
        self.x_sync = float(prm["sync_position_m"])
        self.x_engage = float(prm["engage_position_m"])
        self.x_end = float(prm["end_position_m"])
        self.neutral_band = float(prm["neutral_band_m"])
        self.release_limit = float(prm["release_torque_limit_nm"])
        self.x = 0.0
        self.v = 0.0
        self.force = 0.0  # actuator force on the blocker ring, N
        self.indexed = False  # blocker ring let the sleeve through (speeds were matched)
        self.jammed = False  # faults (plant/faults.py): the rail cannot move ...
        self.sync_failed = False  # ... its synchronisers give no torque, so the blocker ring never indexes

    @property
    def engaged(self) -> str | None:
        if self.x <= -self.x_engage:
            return self.gears[0]
        if self.x >= self.x_engage:
            return self.gears[1]
        return None

    @property
    def in_neutral(self) -> bool:
        return abs(self.x) <= self.neutral_band

    def syncing(self) -> str | None:
        """Gear whose synchroniser is being pressed (blocker ring contact, not yet in mesh)."""
        if self.engaged is None and not self.indexed and abs(self.x) >= self.x_sync - 1e-9 and self.force > 0.0:
            return self.gears[0] if self.x < 0 else self.gears[1]
        return None

    def step(
        self,
        h: float,
        command: float,
        p_red: float,
        p_nom: float,
        other_in_neutral: bool,
        synchronised: bool,
        torque_on_teeth: float,
    ) -> float:
        """Move the rail; returns the oil flow drawn from the reduced line (m^3/s)."""
        cmd = max(-1.0, min(1.0, command))
        self.force = 0.0
        if self.jammed:
            self.v = 0.0
            return 0.0
        if abs(cmd) < self.deadband:
            self.v = 0.0  # the valve holds the rail in its detent
            return 0.0
        v = self.v_max * cmd * math.sqrt(max(p_red, 0.0) / p_nom)
        x_new = self.x + h * v
        lo, hi = -self.x_end, self.x_end
        if not other_in_neutral:  # interlock: only one rail per shaft may leave neutral
            lo, hi = max(lo, -self.neutral_band), min(hi, self.neutral_band)
            if self.x < lo or self.x > hi:
                lo, hi = min(lo, self.x), max(hi, self.x)
        moving_out = abs(x_new) > abs(self.x)
        if abs(self.x) < self.x_sync - 0.5e-3:
            self.indexed = False
        if synchronised and abs(self.x) >= self.x_sync - 1e-9:
            self.indexed = True
        if moving_out and self.engaged is None and not self.indexed and abs(x_new) >= self.x_sync:
            # blocker ring: stop at the sync position and press it with the actuator force
            x_new = math.copysign(max(self.x_sync, abs(self.x)), x_new)
            self.force = p_red * self.area * abs(cmd)
        if not moving_out and self.engaged is not None and abs(torque_on_teeth) > self.release_limit:
            x_new = self.x  # dog teeth loaded: cannot be pulled out
        x_new = max(lo, min(hi, x_new))
        q = self.area * abs(x_new - self.x) / h
        self.v = (x_new - self.x) / h
        self.x = x_new
        return q


class GearActuators:
    def __init__(self, prm: dict) -> None:
        self.rails = [ShiftRail(prm, g) for g in RAIL_GEARS]
        self._shaft_of: list[int] = list(RAIL_SHAFT)
        # cone torque per N of actuator force, per gear (its number of cones): T = F mu r_c n / sin(alpha)
        per_cone = float(prm["sync_friction"]) * float(prm["sync_cone_radius_m"])
        per_cone /= math.sin(math.radians(prm["sync_cone_angle_deg"]))
        self.sync_gain = {g: per_cone * int(n) for g, n in prm["sync_cones"].items()}  # Nm per N at the cone

    def engaged(self, shaft: int) -> str | None:
        for rail, s in zip(self.rails, self._shaft_of):
            if s == shaft and rail.engaged is not None:
                return rail.engaged
        return None

    def syncing(self, shaft: int) -> tuple[str | None, float]:
        """(gear being synchronised on this shaft, its cone's torque capacity in Nm, between idler and hub)."""
        for rail, s in zip(self.rails, self._shaft_of):
            if s == shaft:
                g = rail.syncing()
                if g is not None:
                    return g, 0.0 if rail.sync_failed else self.sync_gain[g] * rail.force
        return None, 0.0

    def step(
        self,
        h: float,
        commands: list[float],
        p_red: tuple[float, float],
        p_nom: float,
        synchronised: tuple[bool, bool],
        shaft_torque: tuple[float, float],
    ) -> tuple[float, float]:
        """Returns the flow drawn from each reduced line."""
        # each shaft's flow summed in rail order; the per-shaft pairs read as named values (a tuple indexed by a
        # variable is built as a Python tuple each time in compiled code)
        q1 = q2 = 0.0
        for i, rail in enumerate(self.rails):
            other_neutral = self.rails[i ^ 1].in_neutral
            if self._shaft_of[i] == 1:
                q1 = q1 + rail.step(h, commands[i], p_red[0], p_nom, other_neutral, synchronised[0], shaft_torque[0])
            else:
                q2 = q2 + rail.step(h, commands[i], p_red[1], p_nom, other_neutral, synchronised[1], shaft_torque[1])
        return q1, q2
