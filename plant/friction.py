"""Friction of a dry organic lining over slip speed and lining temperature, with fade and optional judder.

mu(slip, T) = table(slip) * fade(T) + judder: the table is the lining's kinetic friction at working
temperature over slip speed (a mild positive gradient is what a lining maker aims for: it damps the
shuffle); fade lowers it linearly between fade_start and fade_full to fade_factor; a negative gradient
below judder_band (0 by default) makes the friction fall with slip, the cause of clutch judder, for fault and
robustness tests. Like Simscape Driveline's disk friction clutch (friction over slip speed and temperature).
"""

from __future__ import annotations

import bisect


class LiningFriction:
    def __init__(self, prm: dict) -> None:
        self.slip = [float(x) for x in prm["slip_rad_s"]]
        self.mu = [float(x) for x in prm["mu_kinetic"]]
        self.static_ratio = float(prm["static_over_kinetic"])
        self.fade_start = float(prm["fade_start_degc"])
        self.fade_full = float(prm["fade_full_degc"])
        self.fade_factor = float(prm["fade_factor"])
        self.judder_gradient = float(prm["judder_gradient_per_rad_s"])
        self.judder_band = float(prm["judder_band_rad_s"])

    def table(self, slip_rad_s: float) -> float:
        """Kinetic friction at working temperature (held constant outside the table)."""
        x, xs, ys = abs(slip_rad_s), self.slip, self.mu
        if x <= xs[0]:
            return ys[0]
        if x >= xs[-1]:
            return ys[-1]
        i = bisect.bisect_right(xs, x)
        return ys[i - 1] + (ys[i] - ys[i - 1]) * (x - xs[i - 1]) / (xs[i] - xs[i - 1])

    def fade(self, temp_c: float) -> float:
        """1 below fade_start, fade_factor above fade_full, linear between."""
        if temp_c <= self.fade_start:
            return 1.0
        if temp_c >= self.fade_full:
            return self.fade_factor
        return 1.0 - (1.0 - self.fade_factor) * (temp_c - self.fade_start) / (self.fade_full - self.fade_start)

    def kinetic(self, slip_rad_s: float, temp_c: float) -> float:
        mu = self.table(slip_rad_s) * self.fade(temp_c)
        x = abs(slip_rad_s)
        if self.judder_gradient != 0.0 and x < self.judder_band:
            mu += self.judder_gradient * (x - self.judder_band)  # gradient < 0: higher friction at low slip
        return max(mu, 0.01)
