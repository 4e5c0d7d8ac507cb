"""Driver: pedals from a scenario table, or a speed-following driver for drive cycles."""

from __future__ import annotations

from .scenario import Scenario


class Driver:
    """Speed-following driver: feed-forward from the cycle's slope with a preview, PI on the speed error."""

    def __init__(self, scenario: Scenario, kp: float = 0.08, ki: float = 0.02, preview_s: float = 0.8) -> None:
        self.sc = scenario
        self.kp, self.ki, self.preview = kp, ki, preview_s
        self.integral = 0.0

    def pedals(self, t: float, h: float, v_kmh: float) -> tuple[bool, float, float]:
        """(ignition, accelerator 0..1, brake 0..1) at time t."""
        sc = self.sc
        ignition = sc.ignition(t) >= 0.5
        if sc.speed_kmh is None:
            return ignition, sc.accelerator(t), sc.brake(t)
        target = sc.speed_kmh(t + self.preview)
        slope = sc.speed_kmh(t + self.preview + 0.5) - sc.speed_kmh(t + self.preview - 0.5)  # km/h per s
        err = target - v_kmh
        if target < 0.5 and v_kmh < 2.0:
            self.integral = 0.0
            return ignition, 0.0, 0.4  # hold the car at standstill
        self.integral = min(max(self.integral + self.ki * err * h, -0.3), 0.5)
        u = 0.03 * slope + 0.004 * target + self.kp * err + self.integral
        if u >= 0.0:
            return ignition, min(u, 1.0), 0.0
        return ignition, 0.0, min(-1.5 * u, 1.0)
