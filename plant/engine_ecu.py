"""The engine ECU's torque signal: what ECM_Engine.T_Engine carries is the ECU's estimate, not the torque.

An engine ECU computes its indicated torque from a model of air charge, spark and lambda and subtracts a
friction model; production accuracy is about +-5 % or +-10 Nm, whichever is larger, and the value on the bus
is a task period or two late (10-20 ms). The estimate here: (1 + gain_error) x the true net torque of
`latency_s` ago + offset + a Gaussian error, refreshed in the ECU's task (every `task_s`) and held between.
The truth stays in HIL_Truth3.T_EngineTrue for the judge.
"""

from __future__ import annotations

import random


class TorqueEstimate:
    def __init__(self, prm: dict, h: float) -> None:
        self.gain = 1.0 + float(prm["gain_error"])
        self.offset = float(prm["offset_nm"])
        self.sd = float(prm["noise_nm"])
        self.rng = random.Random(int(prm["seed"]))
        self.task_steps = max(1, round(float(prm["task_s"]) / h))
        n = max(0, round(float(prm["latency_s"]) / h))
        self.history = [0.0] * (n + 1)  # the true torque of the last n steps: a ring
        self.head = 0
        self.k = 0
        self.value = 0.0
        self.noise = 0.0

    def step(self, t_true: float, running: bool) -> float:
        """One plant step with the true net torque: the value on the bus (Nm)."""
        hist = self.history
        hist[self.head] = t_true
        self.head = (self.head + 1) % len(hist)
        if self.k % self.task_steps == 0:
            late = hist[self.head]  # the oldest sample: latency_s ago
            if self.sd > 0.0:
                self.noise = self.rng.gauss(0.0, self.sd)
            # an engine that is not running reports its drag torque exactly as modelled: no offset
            self.value = self.gain * late + ((self.offset + self.noise) if running else 0.0)
        self.k += 1
        return self.value
