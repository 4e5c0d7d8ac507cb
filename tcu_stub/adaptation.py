"""What the TCU learns about its clutches from the bus: kiss point, friction, and a temperature estimate.

Everything here comes from signals the TCU receives (p_Cyl, s_C, n_Engine, n_Shaft, T_Engine) and its own
calibration; never from the emulator's truth frames.

- Kiss point (touch point), from the fill behaviour: the fill ends with a hold pressure just above what the
  disc spring needs, so the plate travels on until the lining's cushion stops it; where it comes to rest
  (p_Cyl at the hold pressure, s_C still), less the cushion's compression at that pressure, is the kiss
  point. Each fill moves the learnt offset part of the way.
- Friction factor, from the engine's torque balance during controlled slip: with one clutch slipping and
  the other open, the clutch carries T_Engine - J_e dw_e/dt; against the characteristic's capacity at the
  measured position, that is the ratio of the actual friction to the calibrated one.
- Clutch temperature: a lumped estimate heated by the estimated slip power (capacity x slip), cooled to
  the oil temperature the TCU receives; conservative by calibration (a lighter, less cooled mass than any
  real plate), so that protection acts early.

The learnt values persist between runs in a small JSON file (`hil tcu --adapt FILE`, `hil run --tcu-adapt`).
"""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Final

from .calibration import AdaptationCal, ThermalProtectionCal

RAD_S_PER_RPM: Final = math.pi / 30.0


@dataclass
class Learnt:
    """One clutch's adaptation: touch-point offset against the calibration (m) and friction factor (-)."""

    touch_offset_m: float = 0.0
    friction_factor: float = 1.0
    kiss_updates: int = 0
    friction_updates: int = 0


def load_learnt(path: Path | None) -> tuple[Learnt, Learnt]:
    if path is None or not path.exists():
        return Learnt(), Learnt()
    data = json.loads(path.read_text())
    return Learnt(**data["K1"]), Learnt(**data["K2"])


def save_learnt(path: Path, learnt: tuple[Learnt, Learnt]) -> None:
    path.write_text(json.dumps({"K1": asdict(learnt[0]), "K2": asdict(learnt[1])}, indent=2))


class KissPointLearner:
    """Each fill that came to rest at the hold pressure (ClutchController.fill_rest) is one kiss-point
    sample: the rest position less the cushion's compression at the hold pressure (kiss_rest_offset_m,
    measured on the nominal unit on the bench); the learnt offset moves part of the way (kiss_gain)."""

    def __init__(self, cal: AdaptationCal) -> None:
        self.offset = float(cal.kiss_rest_offset_m)
        self.gain = float(cal.kiss_gain)
        self.limit = float(cal.kiss_limit_m)

    def update(self, rest_m: float, s_touch_cal: float, learnt: Learnt) -> None:
        measured = rest_m - self.offset - s_touch_cal
        # the first sample is taken whole: before it the calibration is all the TCU knows, and a launch on a unit
        # whose touch point is early by more than the gain leaves would engage it harder than asked
        gain = 1.0 if learnt.kiss_updates == 0 else self.gain
        step = gain * (measured - learnt.touch_offset_m)
        learnt.touch_offset_m = max(-self.limit, min(self.limit, learnt.touch_offset_m + step))
        learnt.kiss_updates += 1


class FrictionLearner:
    """Low-pass of (engine torque balance / characteristic capacity) while exactly one clutch slips."""

    def __init__(self, cal: AdaptationCal, j_engine: float) -> None:
        self.j_engine = j_engine
        self.min_slip = float(cal.friction_min_slip_rpm) * RAD_S_PER_RPM
        self.min_torque = float(cal.friction_min_torque_nm)
        self.tau = float(cal.friction_time_constant_s)
        # quasi-steady engine only: the filtered acceleration lags by ~20 ms, which in a flare is tens of Nm
        self.max_accel = float(cal.friction_max_engine_accel_rad_s2)
        self.other_open_nm = float(cal.friction_other_open_nm)
        self.lo, self.hi = float(cal.friction_factor_min), float(cal.friction_factor_max)
        self.w_prev: float | None = None
        self.alpha = 0.0  # engine acceleration, filtered (rad/s^2)

    def engine_acceleration(self, h: float, n_engine_rpm: float) -> float:
        w = n_engine_rpm * RAD_S_PER_RPM
        if self.w_prev is not None:
            raw = (w - self.w_prev) / h
            self.alpha += (raw - self.alpha) * h / (0.02 + h)  # 20 ms: the speed arrives every 10 ms
        self.w_prev = w
        return self.alpha

    def sample(
        self, h: float, t_engine_nm: float, alpha: float, slip_rad_s: float, char_capacity_nm: float, learnt: Learnt
    ) -> None:
        if abs(slip_rad_s) < self.min_slip or char_capacity_nm < self.min_torque or abs(alpha) > self.max_accel:
            return
        carried = abs(t_engine_nm - self.j_engine * alpha)
        ratio = carried / char_capacity_nm  # the calibrated characteristic at the learnt touch point, without f
        f = learnt.friction_factor + (ratio - learnt.friction_factor) * h / (self.tau + h)
        learnt.friction_factor = max(self.lo, min(self.hi, f))
        learnt.friction_updates += 1


class InertiaPhaseFriction:
    """Friction from a whole up-shift inertia phase, without a derivative: over the phase the on-coming clutch
    carried the engine's torque less what slowed the engine, T_clutch = mean(T_Engine) - J_e (w_end - w_start)
    / duration, against the mean of the characteristic's capacity at the measured positions. The engine
    decelerates too fast there for the sample-wise torque balance (FrictionLearner); the impulse over the
    phase has no such lag."""

    def __init__(self, cal: AdaptationCal, j_engine: float) -> None:
        self.j_engine = j_engine
        self.gain = float(cal.inertia_friction_gain)
        self.min_s = float(cal.inertia_friction_min_s)
        self.min_torque = float(cal.friction_min_torque_nm)
        self.lo, self.hi = float(cal.friction_factor_min), float(cal.friction_factor_max)
        self.reset()

    def reset(self) -> None:
        self.duration = self.torque_int = self.capacity_int = 0.0
        self.w_start: float | None = None
        self.w_last = 0.0

    def sample(self, h: float, t_engine_nm: float, w_engine: float, char_capacity_nm: float) -> None:
        if self.w_start is None:
            self.w_start = w_engine
        self.w_last = w_engine
        self.duration += h
        self.torque_int += t_engine_nm * h
        self.capacity_int += char_capacity_nm * h

    def finish(self, learnt: Learnt) -> None:
        """The phase ended synchronised: one update of the friction factor, then ready for the next."""
        if self.w_start is not None and self.duration >= self.min_s:
            carried = (self.torque_int - self.j_engine * (self.w_last - self.w_start)) / self.duration
            capacity = self.capacity_int / self.duration
            if capacity >= self.min_torque and carried > 0.0:
                ratio = carried / capacity
                f = learnt.friction_factor + self.gain * (ratio - learnt.friction_factor)
                learnt.friction_factor = max(self.lo, min(self.hi, f))
                learnt.friction_updates += 1
        self.reset()


class ClutchTemperature:
    """The TCU's own estimate of a clutch's temperature from the slip power it estimates."""

    def __init__(self, cal: ThermalProtectionCal) -> None:
        self.capacity = float(cal.heat_capacity_j_per_k)
        self.g = float(cal.cooling_w_per_k)
        self.temp = float(cal.start_degc)

    def step(self, h: float, power_w: float, oil_degc: float) -> float:
        self.temp = (self.capacity * self.temp + h * (power_w + self.g * oil_degc)) / (self.capacity + h * self.g)
        return self.temp
