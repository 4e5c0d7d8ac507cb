"""Engine with torque map, friction, idle control, starter, torque intervention; and the ECU's throttle control."""

from __future__ import annotations

import math
from typing import Final

import numpy as np

from .scenario import Table

RPM_PER_RAD_S: Final = 30.0 / math.pi  # (math.pi is np.pi, to the bit)


class Engine:
    def __init__(self, prm: dict) -> None:
        self.map_rpm = np.asarray(prm["full_load_rpm"], dtype=float)
        self.map_nm = np.asarray(prm["full_load_nm"], dtype=float)
        self._map = Table(self.map_rpm, self.map_nm)
        self.f0 = float(prm["friction_offset_nm"])
        self.f1 = float(prm["friction_per_rpm_nm"])
        self.tau = float(prm["torque_time_constant_s"])
        # turbo: the torque above what the engine makes unboosted builds with the charger's spool-up (slow at
        # low engine speed, where the exhaust has little energy), fading to the manifold's lag at full boost speed
        self.na_fraction = float(prm["turbo_unboosted_fraction"])
        self.tau_turbo = float(prm["turbo_time_constant_s"])
        self.boost_rpm = float(prm["turbo_full_boost_rpm"])
        self.t_boost = 0.0  # the boosted part of the combustion torque, after its lag, Nm
        self.tau_iv = float(prm["intervention_time_constant_s"])
        self.idle_rpm = float(prm["idle_rpm"])
        self.kp = float(prm["idle_kp_per_rpm"])
        self.ki = float(prm["idle_ki_per_rpm_s"])
        self.rev_limit = float(prm["rev_limit_rpm"])
        self.starter = float(prm["starter_torque_nm"])
        self.start_rpm = float(prm["start_rpm"])
        self.stall_rpm = float(prm["stall_rpm"])
        self.running = False
        self.idle_int = 0.0
        self.t_comb = 0.0  # combustion torque after the manifold lag, Nm
        self.t_net = 0.0
        self.t_demand = 0.0
        self.throttle = 0.0
        self.intervention_active = False
        self.t_cut = 0.0  # torque taken away by the intervention, after its lag

    def full_load(self, rpm: float) -> float:
        return self._map(rpm)

    def friction(self, rpm: float) -> float:
        return self.f0 + self.f1 * max(rpm, 0.0) if rpm > 1.0 else 0.0

    def step(self, h: float, w: float, ignition: bool, pedal: float, limit_active: bool, limit_nm: float) -> float:
        """Net torque on the crankshaft (Nm) for this step; pedal 0..1."""
        rpm = w * RPM_PER_RAD_S
        if not ignition:
            self.running = False
        elif not self.running and rpm >= self.start_rpm:
            self.running = True
            self.idle_int = 0.0
        elif self.running and rpm < self.stall_rpm:
            self.running = False  # stalled
        full = self.full_load(rpm)
        fric = self.friction(rpm)
        # ECU: torque-based throttle: pedal -> demanded net torque; idle PI keeps idle speed
        err = self.idle_rpm - rpm
        idle = 0.0
        if self.running:
            self.idle_int = min(max(self.idle_int + self.ki * err * h, 0.0), 0.3)
            idle = min(max(self.kp * err + self.idle_int, 0.0), 0.5)
        demand_comb = pedal * full + (1.0 - pedal) * 0.0
        idle_comb = idle * (full + fric)
        comb_target = max(demand_comb + (fric if pedal > 0 else 0.0), idle_comb) if self.running else 0.0
        if rpm > self.rev_limit:
            comb_target = 0.0  # fuel cut
        self.t_demand = comb_target - fric
        self.throttle = comb_target / (full + fric) if full + fric > 0 else 0.0
        # unboosted part: the manifold's lag; the boosted part: the charger's (slower below full boost speed)
        na_max = self.na_fraction * (full + fric)
        na_target = min(comb_target, na_max)
        self.t_comb += (na_target - self.t_comb) * h / (self.tau + h)
        boost_target = comb_target - na_target
        lag = self.tau + (self.tau_turbo - self.tau) * min(max(1.0 - rpm / self.boost_rpm, 0.0), 1.0)
        rising = boost_target > self.t_boost
        self.t_boost += (boost_target - self.t_boost) * h / ((lag if rising else self.tau) + h)
        t_comb = self.t_comb + self.t_boost
        self.intervention_active = bool(limit_active) and self.running
        # spark retard: a fast torque cut that still takes a few firings (first order, tau_iv) to act and to end
        cut = max(t_comb - max(limit_nm + fric, 0.0), 0.0) if self.intervention_active else 0.0
        self.t_cut += (cut - self.t_cut) * h / (self.tau_iv + h)
        t_comb = max(t_comb - self.t_cut, 0.0)
        starter = self.starter if ignition and not self.running and rpm < self.start_rpm else 0.0
        self.t_net = t_comb - fric + starter
        return self.t_net
