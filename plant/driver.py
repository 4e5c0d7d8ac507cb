"""Driver: pedals from a scenario table, or a speed-following driver for drive cycles."""

from __future__ import annotations

from .scenario import Scenario


class Driver:
    """Speed-following driver: looks `preview_s` ahead on the cycle, feeds forward the road load and the
    cycle's acceleration, and closes a PI loop on the speed error; brakes when the demand goes negative.

    The speed error is taken against the cycle only 0.1 s ahead: the acceleration feed-forward already
    anticipates, and a longer preview made the car lead the trace by preview x acceleration (0.3 s: +2.2 km/h
    in steep launches, -2.2 km/h in hard stops of the WLTC).

    The deceleration feed-forward is smaller than the acceleration one: the brake (6 kNm, ~1.3 g) is far
    stronger per pedal fraction than the engine, and drag and engine braking already slow the car."""

    def __init__(
        self,
        scenario: Scenario,
        kp: float = 0.15,
        ki: float = 0.03,
        preview_s: float = 0.1,
        accel_preview_s: float = 0.8,
        ff_speed: float = 0.0045,
        ff_accel: float = 0.05,
        ff_decel: float = 0.012,
        brake_gain: float = 1.2,
    ) -> None:
        self.sc = scenario
        self.kp, self.ki, self.preview, self.accel_preview = kp, ki, preview_s, accel_preview_s
        self.ff_speed, self.ff_accel, self.ff_decel, self.brake_gain = ff_speed, ff_accel, ff_decel, brake_gain
        self.integral = 0.0

    def pedals(self, t: float, h: float, v_kmh: float) -> tuple[bool, float, float]:
        """(ignition, accelerator 0..1, brake 0..1) at time t."""
        sc = self.sc
        ignition = sc.ignition(t) >= 0.5
        cyc = sc.speed_kmh
        if cyc is None:
            acc, brk = sc.accelerator, sc.brake
            return ignition, acc(t) if acc is not None else 0.0, brk(t) if brk is not None else 0.0
        target = cyc(t + self.preview)
        ta = t + self.accel_preview
        accel = cyc(ta + 0.5) - cyc(ta - 0.5)  # km/h per s, looked at ahead: pedals act with a lag
        if cyc(t + self.accel_preview) < 0.5 and cyc(t) < 0.5 and v_kmh < 3.0:
            self.integral = 0.0
            return ignition, 0.0, 0.5  # hold the car at standstill
        err = target - v_kmh
        ff = (self.ff_accel if accel > 0.0 else self.ff_decel) * accel
        u = self.ff_speed * target + ff + self.kp * err + self.integral
        if -1.0 / self.brake_gain < u < 1.0:  # integrate only while neither pedal is saturated
            self.integral = min(max(self.integral + self.ki * err * h, -0.3), 0.4)
        if u >= 0.0:
            return ignition, min(u, 1.0), 0.0
        return ignition, 0.0, min(-self.brake_gain * u, 1.0)
