"""On-board diagnosis of the TCU stub: plausibility monitors on what it receives, each with a debounce.

The monitors know only the bus and the TCU's own calibration and commands (never the plant's parameters
or its HIL_* truth). A fault, once confirmed, stays latched for the drive (as production firmware keeps
it until the next ignition cycle); the TCU (tcu.py) chooses the reaction:
- a half-transmission whose clutch does not do what it is told (VALVE), whose pressure or position sensor is
  implausible (PRESSURE, POSITION) or whose reducing valve is off its set point (REDUCER): vent that half
  through its safety valve and drive on the other half's gears (limp home);
- the supply pressure too low (SUPPLY_LOW): limit the engine's torque;
- a speed sensor reading nothing while the others say the car moves: substitute it from the others;
- a rail that does not reach its gear: refuse that rail's gears (GEAR_LOCKOUT).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Final

from dbc.values import TcuFault as Fault

from .calibration import Calibration
from .clutch_control import ClutchController, Phase

#: the faults of one half-transmission (its clutch, its sensors, its reducing valve) -> that half (0, 1)
HALF_FAULTS: dict[int, int] = {
    int(f) + i: i for f in (Fault.VALVE_K1, Fault.PRESSURE_K1, Fault.POSITION_K1, Fault.REDUCER_K1) for i in (0, 1)
}


def half_of(fault: int) -> int | None:
    """The half a fault vents (None: not a fault of one half)."""
    return HALF_FAULTS.get(int(fault))


class Debounce:
    """True once `condition` has held for `hold_s` without a break."""

    def __init__(self, hold_s: float) -> None:
        self.hold_s = float(hold_s)
        self.time = 0.0

    def update(self, condition: bool, h: float) -> bool:
        self.time = self.time + h if condition else 0.0
        return self.time >= self.hold_s


@dataclass
class HalfInputs:
    """One half-transmission's signals this step (bar, m, rpm)."""

    p_cyl: float
    s_c: float
    p_red: float
    n_shaft: float
    gear_engaged: bool  # a gear of this half is engaged (from the rail positions)
    n_shaft_expected: float  # ratio x output speed of that gear (0 if none)


_OPEN: Final = Phase.OPEN
_ACTIVE: Final = Phase.ACTIVE


class Diagnosis:
    def __init__(self, cal: Calibration) -> None:
        d = cal.diagnosis
        self.cal = d
        # the calibration as typed attributes: read every step (compiled, a float attribute is a C field)
        self.engaged_margin_m = float(d.engaged_margin_m)
        self.pressure_error_bar = float(d.pressure_error_bar)
        self.min_target_nm = float(d.min_target_nm)
        self.reducer_min_bar = float(d.reducer_min_bar)
        self.reducer_max_bar = float(d.reducer_max_bar)
        self.sensor_margin_bar = float(d.sensor_margin_bar)
        self.open_margin_m = float(d.open_margin_m)
        self.stuck_travel_m = float(d.stuck_travel_m)
        self.open_pressure_margin_bar = float(d.open_pressure_margin_bar)
        self.clamp_margin_bar = float(d.clamp_margin_bar)
        self.stuck_pressure_bar = float(d.stuck_pressure_bar)
        self.supply_min_bar = float(d.supply_min_bar)
        self.supply_ok_bar = float(d.supply_ok_bar)
        self.speed_min_rpm = float(d.speed_min_rpm)
        self.speed_zero_rpm = float(d.speed_zero_rpm)
        self.output_min_kmh = float(d.output_min_kmh)
        self.rail_travel_mm = float(d.rail_travel_mm)
        h = (0, 1)
        self.uncommanded = [Debounce(d.uncommanded_s) for _ in h]
        self.no_pressure = [Debounce(d.no_pressure_s) for _ in h]
        self.over_pressure = [Debounce(d.over_pressure_s) for _ in h]
        self.p_above_red = [Debounce(d.sensor_s) for _ in h]
        self.p_open = [Debounce(d.open_pressure_s) for _ in h]
        self.s_lost = [Debounce(d.sensor_s) for _ in h]
        self.reducer = [Debounce(d.reducer_s) for _ in h]
        self.shaft = [Debounce(d.speed_s) for _ in h]
        self.output = Debounce(d.speed_s)
        self.supply = Debounce(d.supply_s)
        self.rail = [Debounce(d.rail_s) for _ in range(4)]
        self.rail_start = [0.0, 0.0, 0.0, 0.0]  # where each rail was when it began to be driven
        self.supply_seen = False  # the supply has come up once (no SUPPLY_LOW while it charges after start)
        self.s_last = [0.0, 0.0]
        self.p_at_s_change = [0.0, 0.0]
        self.p_last = [0.0, 0.0]
        self.s_at_p_change = [0.0, 0.0]
        self.enabled = d.enabled
        self.confirmed: list[Fault] = []  # in the order seen; latched
        self._valve = (Fault.VALVE_K1, Fault.VALVE_K2)
        self._pressure = (Fault.PRESSURE_K1, Fault.PRESSURE_K2)
        self._position = (Fault.POSITION_K1, Fault.POSITION_K2)
        self._reducer = (Fault.REDUCER_K1, Fault.REDUCER_K2)
        self._speed = (Fault.SPEED_SHAFT1, Fault.SPEED_SHAFT2)
        self._rails = (Fault.RAIL1, Fault.RAIL2, Fault.RAIL3, Fault.RAIL4)

    def _confirm(self, fault: Fault) -> None:
        if fault not in self.confirmed:
            self.confirmed.append(fault)

    def update(
        self,
        h: float,
        clutches: tuple[ClutchController, ClutchController],
        halves: tuple[HalfInputs, HalfInputs],
        p_supply: float,
        v_kmh: float,
        n_output: float,
        rails_moving: tuple[bool, bool, bool, bool],
        rail_mm: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0),
    ) -> None:
        if not self.enabled:
            return
        for i in (0, 1):
            c, x = clutches[i], halves[i]
            if self._valve[i] in self.confirmed:
                continue
            p_cyl, s_c, p_red = x.p_cyl, x.s_c, x.p_red
            s_touch, p_touch, p_set, phase = c.s_touch, c.p_touch, c.p_set, c.phase
            # the clutch engages although it is told to stay open: a stuck or leaking valve
            engaged = s_c > s_touch + self.engaged_margin_m and p_cyl > p_touch
            if self.uncommanded[i].update(phase is _OPEN and engaged, h):
                self._confirm(self._valve[i])
            # it cannot build the pressure it is asked for, with the reduced line there to give it
            short = phase is _ACTIVE and p_set < p_red - 1.0 and p_cyl < p_set - self.pressure_error_bar
            if self.no_pressure[i].update(short and c.target_nm > self.min_target_nm, h):
                self._confirm(self._valve[i])
            # ... or it holds more pressure than asked for, well below what the reduced line could give: the valve
            # does not meter (stuck open); a clutch that cannot be opened any more
            over = phase is _ACTIVE and p_cyl > p_set + self.pressure_error_bar and p_set < p_red - 2.0
            if self.over_pressure[i].update(over, h):
                self._confirm(self._valve[i])
            # a cylinder cannot hold more than its supply; an open clutch (by its position) holds no pressure
            above = p_cyl > max(p_red, self.reducer_max_bar) + self.sensor_margin_bar
            open_by_position = s_c < s_touch - self.open_margin_m
            # ... and a pressure reading that has not changed at all while the plate travelled into the cushion
            # (before the touch point the piston may stroke at a steady fill pressure; beyond it, it cannot)
            if p_cyl != self.p_last[i]:
                self.p_last[i], self.s_at_p_change[i] = p_cyl, s_c
            travel = max(s_c, s_touch) - max(self.s_at_p_change[i], s_touch)
            p_stuck = abs(travel) > self.stuck_travel_m
            if (
                self.p_above_red[i].update(above, h)
                or self.p_open[i].update(
                    phase is _OPEN and open_by_position and p_cyl > p_touch + self.open_pressure_margin_bar, h
                )
                or p_stuck
            ):
                self._confirm(self._pressure[i])
            # the position says open while the pressure clamps it well past the touch point (lost), or it has not
            # moved while the pressure went through several bar (stuck)
            if s_c != self.s_last[i]:
                self.s_last[i], self.p_at_s_change[i] = s_c, p_cyl
            lost = p_cyl > p_touch + self.clamp_margin_bar and s_c < s_touch - self.open_margin_m
            stuck = abs(p_cyl - self.p_at_s_change[i]) > self.stuck_pressure_bar
            if self.s_lost[i].update(lost, h) or stuck:
                self._confirm(self._position[i])
            if self.supply_seen and self.reducer[i].update(
                p_supply > self.supply_min_bar and not self.reducer_min_bar < p_red < self.reducer_max_bar, h
            ):
                self._confirm(self._reducer[i])
            dropout = x.gear_engaged and x.n_shaft_expected > self.speed_min_rpm and x.n_shaft < self.speed_zero_rpm
            if self.shaft[i].update(dropout, h):
                self._confirm(self._speed[i])
        if self.output.update(v_kmh > self.output_min_kmh and abs(n_output) < self.speed_zero_rpm, h):
            self._confirm(Fault.SPEED_OUTPUT)
        if p_supply > self.supply_ok_bar:
            self.supply_seen = True
        if self.supply_seen and self.supply.update(p_supply < self.supply_min_bar, h):
            self._confirm(Fault.SUPPLY_LOW)
        for r in range(4):
            driven = rails_moving[r]
            # driven all the time without getting anywhere: jammed, or held at its blocker ring for good
            if not driven or self.rail[r].time == 0.0:
                self.rail_start[r] = rail_mm[r]
            stuck = driven and abs(rail_mm[r] - self.rail_start[r]) < self.rail_travel_mm
            if self.rail[r].update(stuck, h):
                self._confirm(self._rails[r])

    def failed_half(self) -> int | None:
        """The half (0, 1) to vent: the first confirmed clutch, sensor or reducing-valve fault."""
        return next((half_of(f) for f in self.confirmed if half_of(f) is not None), None)
