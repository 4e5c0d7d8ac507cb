"""The gearbox layout as the TCU knows it (its calibration, [gearbox] rail_of), and the position control of the
four gear rails towards the gear preselected on each shaft."""

from __future__ import annotations

from typing import Final

from .calibration import Calibration

X_GA: Final[tuple[str, ...]] = ("x_GA1", "x_GA2", "x_GA3", "x_GA4")  # rail positions (mm), as received
S_GA: Final[tuple[str, ...]] = ("S_GA1", "S_GA2", "S_GA3", "S_GA4")  # rail valve commands, as sent
#: the order in which the TCU walks its forward gears (the shift map's one step at a time)
FORWARD: Final[tuple[str, ...]] = ("1", "2", "3", "4", "5", "6", "7")


class GearLayout:
    """Each gear's rail and direction, and its shaft: rails 0-1 are on the odd shaft (K1, shaft 0), rails 2-3 on
    the even shaft (K2, shaft 1)."""

    def __init__(self, cal: Calibration) -> None:
        self.rail_of: dict[str, tuple[int, int]] = dict(cal.gearbox.rail_of)
        self.shaft: dict[str, int] = {g: rail // 2 for g, (rail, _) in self.rail_of.items()}
        self.forward: tuple[str, ...] = tuple(g for g in FORWARD if g in self.rail_of)
        #: per shaft, its gears in rail_of's order: (gear, rail, direction)
        self.shaft_gears: tuple[tuple[tuple[str, int, float], ...], ...] = tuple(
            tuple((g, rail, float(sign)) for g, (rail, sign) in self.rail_of.items() if rail // 2 == shaft)
            for shaft in (0, 1)
        )

    def shaft_of(self, gear: str) -> int:
        """0 for a gear on the odd shaft (K1), 1 for one on the even shaft (K2)."""
        return self.shaft[gear]

    def lowest_forward(self, shaft: int) -> str:
        """The lowest forward gear on `shaft` (the launch gear of limp home on that half)."""
        return next(g for g in self.forward if self.shaft[g] == shaft)


class RailControl:
    """One-sided position control of the rails (see rail_command), interlock-aware."""

    def __init__(self, cal: Calibration, layout: GearLayout) -> None:
        ga = cal.gear_actuator
        self.layout = layout
        self.hold_band_mm = ga.hold_band_mm
        self.gain_per_mm = ga.gain_per_mm
        self.engaged_mm = ga.engaged_mm
        self.engaged_threshold_mm = ga.engaged_threshold_mm
        self.neutral_mm = ga.neutral_mm
        self.neutral_stop_mm = ga.neutral_stop_mm
        self.neutral_slow_from_mm = ga.neutral_slow_from_mm
        self.neutral_fast = ga.neutral_fast_command
        self.neutral_slow = ga.neutral_slow_command

    def engaged(self, inp: dict[str, float], gear: str) -> bool:
        rail, sign = self.layout.rail_of[gear]
        return sign * inp.get(X_GA[rail], 0.0) >= self.engaged_threshold_mm

    def engaged_gear(self, inp: dict[str, float], shaft: int) -> str | None:
        threshold = self.engaged_threshold_mm
        for g, rail, sign in self.layout.shaft_gears[shaft]:
            if sign * inp.get(X_GA[rail], 0.0) >= threshold:
                return g
        return None

    def commands(self, inp: dict[str, float], preselect: list[str | None], vent: list[bool]) -> dict[str, float]:
        """The four rails' valve commands towards the preselected gear on each shaft (a vented half: none)."""
        want = [0.0, 0.0, 0.0, 0.0]
        x = [inp.get("x_GA1", 0.0), inp.get("x_GA2", 0.0), inp.get("x_GA3", 0.0), inp.get("x_GA4", 0.0)]
        for shaft in (0, 1):
            g = preselect[shaft]
            if g is None or vent[shaft]:
                continue
            rail, sign = self.layout.rail_of[g]
            if abs(x[rail ^ 1]) > self.neutral_mm:
                continue  # take the other rail of this shaft to neutral first
            want[rail] = sign * self.engaged_mm
        out = {}
        for i in range(4):
            out[S_GA[i]] = self.rail_command(want[i], x[i])
        return out

    def rail_command(self, want_mm: float, x_mm: float) -> float:
        """One rail's valve command, correct for a position frame of any age up to its timeout.

        x_GA comes every 20 ms and may be a cycle old at the read: a rail at full speed covers the whole travel
        in that time, so a two-sided position loop hunts (a bench's drifting phase flipped S_GA 300-1000 times a
        run and drained the supply). Instead the commands are one-sided:
        - into a gear: towards its end stop only, never back (the end stop and the detent hold it there), and
          nothing once within the hold band of it;
        - to neutral: towards the centre only, at a speed whose travel over a stale frame stays inside the
          neutral band near it, and nothing once inside the stop band: never across the centre.
        """
        if want_mm != 0.0:
            sign = 1.0 if want_mm > 0.0 else -1.0
            left = sign * (want_mm - x_mm)  # travel still to go towards the end stop
            if left <= self.hold_band_mm:
                return 0.0
            u = self.gain_per_mm * left
            return sign * (1.0 if u > 1.0 else u)
        d = abs(x_mm)
        if d <= self.neutral_stop_mm:
            return 0.0
        u = self.neutral_fast if d > self.neutral_slow_from_mm else self.neutral_slow
        return -u if x_mm > 0.0 else u
