"""Condition-based cascade clutch control (paper section 3, figures 7 and 8).

Inner loop: PI on cylinder pressure -> valve command S_CCV. Outer loop: PI on
clutch position -> pressure set point; the target position comes from the
target capacity through the clutch characteristic. Pre-fill and emptying run
on the inner loop only. At the hand-over from pre-fill to active the outer
integrator starts at the last pre-fill pressure (bumpless); after emptying the
inner integrator is reset (anti-windup) so S_CCV returns to about zero at once.
"""

from __future__ import annotations

import bisect
import math
from typing import Final

from dbc.values import ClutchPhase as Phase  # PhaseK1/PhaseK2 of the DBC

from .calibration import Calibration

_OPEN: Final = Phase.OPEN  # module constants: compiled, a static instead of an attribute lookup on the enum
_PREFILL: Final = Phase.PREFILL
_ACTIVE: Final = Phase.ACTIVE
_EMPTYING: Final = Phase.EMPTYING


class PI:
    """PI with output limits and conditional integration (no integration into saturation)."""

    def __init__(self, kp: float, ki: float, lo: float, hi: float) -> None:
        self.kp, self.ki, self.lo, self.hi = kp, ki, lo, hi
        self.i = 0.0

    def reset(self, i: float = 0.0) -> None:
        self.i = i

    def update(self, err: float, h: float) -> float:
        u = self.kp * err + self.i
        if self.lo < u < self.hi or (u >= self.hi and err < 0) or (u <= self.lo and err > 0):
            self.i += self.ki * err * h
        return min(max(self.kp * err + self.i, self.lo), self.hi)


class ClutchCharacteristic:
    """Capacity over position (the TCU is given it); monotone, so it inverts by interpolation."""

    def __init__(self, position_m, capacity_nm) -> None:
        self.s = [float(x) for x in position_m]
        self.t = [float(x) for x in capacity_nm]
        if len(self.s) != len(self.t) or len(self.s) < 2 or any(b <= a for a, b in zip(self.s, self.s[1:])):
            raise ValueError("clutch characteristic: positions must rise, one capacity per position")

    def position(self, capacity: float) -> float:
        return _interp(capacity, self.t, self.s)

    def capacity(self, position: float) -> float:
        return _interp(position, self.s, self.t)


def _interp(x: float, xs: list[float], ys: list[float]) -> float:
    """np.interp for one point (held constant outside the table), without numpy's per-call overhead.

    Like plant.scenario.Table, which the TCU does not import: the controller knows nothing of the plant."""
    if x <= xs[0]:
        return ys[0]
    if x >= xs[-1]:
        return ys[-1]
    i = bisect.bisect_right(xs, x)
    x0, x1 = xs[i - 1], xs[i]  # x0 <= x < x1
    return ys[i - 1] + (ys[i] - ys[i - 1]) * (x - x0) / (x1 - x0)


class ClutchController:
    def __init__(self, cal: Calibration) -> None:
        ch = cal.clutch_characteristic
        self.char = ClutchCharacteristic(ch.position_m, ch.capacity_nm)
        self.s_touch_cal = float(ch.touch_point_m)
        self.s_touch = self.s_touch_cal  # with the learnt offset (set_learnt)
        self.touch_offset = 0.0
        self.friction_factor = 1.0
        self.p_touch = float(ch.touch_pressure_bar)
        il, ol = cal.inner_loop, cal.outer_loop
        self.inner = PI(il.kp_per_bar, il.ki_per_bar_s, -1.0, 1.0)
        self.kp_active, self.kp_fill = float(il.kp_per_bar), float(il.fill_kp_per_bar)
        self.kp_active_cal = self.kp_active
        self.gain_temps = [float(x) for x in il.oil_temperature_degc]
        self.gain_factors = [float(x) for x in il.active_gain_factor]
        self.outer = PI(ol.kp_bar_per_m, ol.kp_bar_per_m / ol.ti_s, 0.0, float(ol.max_pressure_bar))
        pf, em = cal.prefill, cal.emptying
        self.p_fill_cal = float(pf.fill_pressure_bar)
        self.p_fill = self.p_fill_cal
        self.fill_temps = [float(x) for x in pf.oil_temperature_degc]
        self.fill_pressure_factors = [float(x) for x in pf.fill_pressure_factor]
        self.fill_timeout_factors = [float(x) for x in pf.timeout_factor]
        self.fast_margin = float(pf.fast_fill_margin_m)
        self.p_hold = self.p_touch + float(pf.hold_pressure_margin_bar)
        self.fill_timeout_cal = float(pf.timeout_s)
        self.fill_timeout = self.fill_timeout_cal
        self._oil_degc = math.nan
        self.rest_speed = float(pf.rest_speed_m_per_s)
        self.rest_time = float(pf.rest_time_s)
        self.rest_pressure_tol = float(pf.rest_pressure_tolerance_bar)
        self._s_prev: float | None = None
        self._v = 0.0  # plate speed, filtered (m/s)
        self._resting = 0.0
        self.fill_rest: float | None = None  # where the last fill came to rest at the hold pressure: kiss point
        self.p_empty = float(em.done_pressure_bar)
        self.empty_timeout = float(em.timeout_s)
        self.phase = Phase.OPEN
        self.t_phase = 0.0
        self.target_nm = 0.0
        self.p_set = 0.0
        self.s_set = 0.0
        self.command = 0.0

    def _enter(self, phase: Phase, t: float) -> None:
        self.phase, self.t_phase = phase, t

    # what the TCU has learnt and measured (tcu_stub/adaptation.py)
    def set_learnt(self, touch_offset_m: float, friction_factor: float) -> None:
        self.touch_offset, self.friction_factor = touch_offset_m, friction_factor
        self.s_touch = self.s_touch_cal + touch_offset_m

    def set_oil_temperature(self, oil_degc: float) -> None:
        """Cold oil fills slower (laminar passages, stiffer spools): a higher fill pressure, a longer timeout, and a
        higher pressure-loop gain once the clutch is clamped."""
        if oil_degc == self._oil_degc:
            return  # T_Oil arrives in whole degrees: the tables are interpolated only when it changes
        self._oil_degc = oil_degc
        self.p_fill = self.p_fill_cal * _interp(oil_degc, self.fill_temps, self.fill_pressure_factors)
        self.fill_timeout = self.fill_timeout_cal * _interp(oil_degc, self.fill_temps, self.fill_timeout_factors)
        self.kp_active = self.kp_active_cal * _interp(oil_degc, self.gain_temps, self.gain_factors)

    def characteristic_at(self, s_m: float) -> float:
        """The calibrated characteristic at s, shifted by the learnt touch point (no friction factor)."""
        return self.char.capacity(s_m - self.touch_offset)

    def capacity_at(self, s_m: float) -> float:
        """Capacity at plate position s as the TCU now believes it (characteristic, learnt offset and friction)."""
        return self.friction_factor * self.char.capacity(s_m - self.touch_offset)

    def position_for(self, capacity_nm: float) -> float:
        return self.char.position(capacity_nm / self.friction_factor) + self.touch_offset

    # requests from the shift logic
    def request_prefill(self, t: float) -> None:
        if self.phase is _OPEN or self.phase is _EMPTYING:
            self.inner.reset()
            self._resting = 0.0
            self._enter(Phase.PREFILL, t)

    def request_open(self, t: float) -> None:
        if self.phase is _PREFILL or self.phase is _ACTIVE:
            self._enter(Phase.EMPTYING, t)

    def force_open(self, t: float) -> None:
        self.inner.reset()
        self.outer.reset()
        self.target_nm = 0.0
        self._enter(Phase.OPEN, t)

    @property
    def ready(self) -> bool:
        """Pre-fill finished: the clutch is at its touch point and under position control."""
        return self.phase is _ACTIVE

    def update(self, t: float, h: float, target_nm: float, p_bar: float, s_m: float) -> float:
        """One control step; returns S_CCV in -1..1."""
        self.target_nm = max(0.0, target_nm)
        if self._s_prev is not None:
            self._v += ((s_m - self._s_prev) / h - self._v) * h / (0.004 + h)  # the frame comes every 2 ms
        self._s_prev = s_m
        if self.phase is _PREFILL:
            # fast fill, then a fill-hold just above the touch pressure: the plate comes to rest on the lining's
            # cushion (the disc spring alone cannot hold it against the hold pressure), at the kiss point
            holding = s_m >= self.s_touch - self.fast_margin
            self.p_set = self.p_hold if holding else self.p_fill
            at_rest = holding and abs(self._v) < self.rest_speed and p_bar >= self.p_hold - self.rest_pressure_tol
            self._resting = self._resting + h if at_rest else 0.0
            if self._resting >= self.rest_time or t - self.t_phase > self.fill_timeout:
                if self._resting >= self.rest_time:
                    self.fill_rest = s_m
                self.outer.reset(max(p_bar, self.p_touch))  # bumpless: start at the last pre-fill pressure
                self._enter(Phase.ACTIVE, t)
        if self.phase is _ACTIVE:
            self.s_set = self.position_for(self.target_nm)
            self.p_set = self.outer.update(self.s_set - s_m, h)
        elif self.phase is _EMPTYING:
            self.p_set = 0.0
            if p_bar < self.p_empty or t - self.t_phase > self.empty_timeout:
                self.inner.reset()  # anti-windup: S_CCV back to about zero at once (figure 10)
                self._enter(Phase.OPEN, t)
        if self.phase is _OPEN:
            self.p_set = 0.0
            self.command = 0.0
            return 0.0
        # condition-based gain: soft volume while filling or emptying, stiff once the clutch is clamped
        self.inner.kp = self.kp_active if self.phase is _ACTIVE else self.kp_fill
        self.command = self.inner.update(self.p_set - p_bar, h)
        return self.command
