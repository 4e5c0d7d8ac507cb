"""Shift map over accelerator pedal and engine speed, with hysteresis and a minimum time in gear."""

from __future__ import annotations

from .calibration import Calibration

GEARS = ("1", "2", "3", "4", "5", "6", "7")


class ShiftMap:
    def __init__(self, cal: Calibration) -> None:
        sh = cal.shift
        self.ratios = cal.gearbox.ratios
        self.up_base, self.up_slope = float(sh.up_rpm_base), float(sh.up_rpm_slope)
        self.dn_base, self.dn_slope = float(sh.down_rpm_base), float(sh.down_rpm_slope)
        self.min_time = sh.min_gear_time_s
        self.up_margin = float(sh.up_margin_rpm)

    def engine_rpm(self, gear: str, n_output_rpm: float) -> float:
        """Engine speed in `gear` for the output (wheel) speed; the ratios are overall (gear x final drive)."""
        return self.ratios[gear] * n_output_rpm

    def desired(
        self, gear: str, n_output_rpm: float, pedal: float, time_in_gear: float, allowed: tuple[str, ...] = GEARS
    ) -> str:
        """Next gear to shift to (one step at a time through the `allowed` gears: limp home skips the gears
        of a failed half), or the current gear."""
        if gear not in allowed or time_in_gear < self.min_time:
            return gear
        i = allowed.index(gear)
        rpm = self.engine_rpm(gear, n_output_rpm)
        if i + 1 < len(allowed) and rpm > self.up_base + self.up_slope * pedal:
            nxt = allowed[i + 1]
            if self.engine_rpm(nxt, n_output_rpm) > self.dn_base + self.dn_slope * pedal + self.up_margin:
                return nxt
        if i > 0 and rpm < self.dn_base + self.dn_slope * pedal:
            return allowed[i - 1]
        return gear
