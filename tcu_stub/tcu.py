"""The TCU stub: shift sequencing, launch, stop, gear preselection and fail-safe around two clutch controllers.

`Tcu.step(t, inputs, stale)` takes the decoded plant signals (DBC names) and
returns every TCU signal of the DBC.
"""

from __future__ import annotations

import enum
import math
import tomllib
from collections.abc import Mapping
from pathlib import Path

from .clutch_control import ClutchController, Phase
from .shift_strategy import GEARS, ShiftMap

PARAMS = Path(__file__).resolve().parent / "params.toml"
GEAR_CODE = {"N": 0, "1": 1, "2": 2, "3": 3, "4": 4, "5": 5, "6": 6, "7": 7, "R": 8}
RAIL_OF = {"1": (0, -1), "3": (0, 1), "5": (1, -1), "7": (1, 1), "2": (2, -1), "4": (2, 1), "6": (3, -1), "R": (3, 1)}
#: Messages whose loss is a fault: without them the clutches cannot be controlled.
CRITICAL_RX = ("MECH_Clutch", "MECH_Speeds", "ECM_Engine")
X_GA = ("x_GA1", "x_GA2", "x_GA3", "x_GA4")  # rail positions (mm), as received
#: Every signal the TCU reads (checked at start-up against what the DBC says the TCU receives)
INPUTS = (
    *X_GA,
    "AccelPedal",
    "BrakePedal",
    "EngineRunning",
    "T_Engine",
    "T_EngineDemand",
    "n_Engine",
    "n_Output",
    "n_Shaft1",
    "n_Shaft2",
    "p_Cyl1",
    "p_Cyl2",
    "s_C1",
    "s_C2",
    "v_Vehicle",
)
S_GA = ("S_GA1", "S_GA2", "S_GA3", "S_GA4")  # rail valve commands, as sent


class ShiftPhase(enum.IntEnum):
    NONE = 0
    PRESELECT = 1
    PREFILL = 2
    TORQUE = 3
    INERTIA = 4
    FINISH = 5
    LAUNCH = 6


class Fault(enum.IntEnum):
    NONE = 0
    RX_TIMEOUT = 1
    RX_E2E = 2
    PLANT_FAULT = 3


def shaft_of(gear: str) -> int:
    """0 for the odd shaft (K1), 1 for the even shaft (K2)."""
    return 0 if gear in ("1", "3", "5", "7") else 1


def load_tcu_params(path: str | Path | None = None) -> dict:
    with open(path or PARAMS, "rb") as f:
        return tomllib.load(f)


class Tcu:
    def __init__(self, params: dict | None = None, h: float = 0.001) -> None:
        prm = params or load_tcu_params()
        self.prm = prm
        self.h = h
        self.k = (ClutchController(prm), ClutchController(prm))
        self.map = ShiftMap(prm)
        self.sh = prm["shift"]
        self.la = prm["launch"]
        self.ga = prm["gear_actuator"]
        self.ga_hold_band_mm = float(self.ga["hold_band_mm"])
        self.ga_gain_per_mm = float(self.ga["gain_per_mm"])
        self.ratios = prm["gearbox"]["ratios"]
        self.j_e = float(prm["engine"]["inertia_kg_m2"])
        self.dither = prm["dither"]
        self.recover_s = float(prm["faults"]["rx_timeout_recover_s"])
        self.gear = "1"  # gear whose clutch carries (or will carry) the torque
        self.target = "1"
        self.preselect: list[str | None] = ["1", "2"]  # gear wanted on each shaft
        self.phase = ShiftPhase.NONE
        self.t_phase = 0.0
        self.t_gear = 0.0
        self.shift_count = 0
        self.fault = Fault.NONE
        self.seen_plant = False
        self.t_fresh: float | None = None
        self.t_before = 0.0
        self.alpha = 0.0
        self.launching = False
        self.resuming = False  # re-engaging a gear at speed (after a fault, or started while rolling)
        self.closed = [False, False]
        self.targets = [0.0, 0.0]
        self.intervention = (False, 1000.0)
        self.stopped = True
        self.off_shaft = 0
        self.slip0: float | None = None
        self.shift_up = True

    # -- helpers ------------------------------------------------------------
    def _enter(self, phase: ShiftPhase, t: float) -> None:
        self.phase, self.t_phase = phase, t

    def _engaged(self, inp: Mapping[str, float], gear: str) -> bool:
        rail, sign = RAIL_OF[gear]
        return sign * inp.get(X_GA[rail], 0.0) >= self.ga["engaged_threshold_mm"]

    def _rail_commands(self, inp: Mapping[str, float]) -> dict[str, float]:
        """Position control of the four rails towards the preselected gear on each shaft (interlock-aware)."""
        want = [0.0, 0.0, 0.0, 0.0]
        for shaft in (0, 1):
            g = self.preselect[shaft]
            if g is None:
                continue
            rail, sign = RAIL_OF[g]
            other = rail ^ 1
            if abs(inp.get(X_GA[other], 0.0)) > 1.0:
                continue  # take the other rail of this shaft to neutral first
            want[rail] = sign * self.ga["engaged_mm"]
        out = {}
        hold, gain = self.ga_hold_band_mm, self.ga_gain_per_mm
        for i in range(4):
            err = want[i] - inp.get(X_GA[i], 0.0)
            out[S_GA[i]] = 0.0 if abs(err) < hold else max(-1.0, min(1.0, gain * err))
        return out

    def _closed_target(self, t_in: float) -> float:
        return self.sh["closed_margin"] * max(t_in, 0.0) + self.sh["closed_offset_nm"]

    def _open_both(self, t: float, force: bool) -> None:
        """Both clutches open (drained at once if `force`, else through emptying); no launch, resume or shift."""
        for c in self.k:
            if force:
                c.force_open(t)
            else:
                c.request_open(t)
        self.closed = [False, False]
        self.launching = self.resuming = False
        self.phase = ShiftPhase.NONE

    def _lock(self, shaft: int, targets: list[float], t_in: float) -> None:
        """The slipping clutch on `shaft` has caught the shaft speed (launch or resume): closed, driving on."""
        self.launching = self.resuming = False
        self.closed[shaft] = True
        self.phase = ShiftPhase.NONE
        self.t_gear = 0.0
        targets[shaft] = self._closed_target(t_in)

    def _safe_outputs(self, t: float, inp: Mapping[str, float]) -> dict[str, float]:
        self._open_both(t, force=True)
        # ask the engine to hold its speed against the open clutches rather than flare to the rev limit
        self.intervention = (True, 0.0)
        return self._outputs(inp, [-1.0, -1.0], {name: 0.0 for name in S_GA})

    # -- main step ----------------------------------------------------------
    def step(self, t: float, inp: Mapping[str, float], stale: frozenset[str] = frozenset()) -> dict[str, float]:
        lost = [m for m in CRITICAL_RX if m in stale]
        if lost:
            if self.seen_plant:
                self.fault = Fault.RX_TIMEOUT
            self.t_fresh = None
            return self._safe_outputs(t, inp)
        if not self.seen_plant:
            self.seen_plant = True
            self._restart(t, inp)  # start from the plant's state: a TCU (re)started while the car rolls
        if self.fault is not Fault.NONE:
            if self.t_fresh is None:
                self.t_fresh = t
            if t - self.t_fresh < self.recover_s:
                return self._safe_outputs(t, inp)
            self.fault = Fault.NONE  # plant is back: restart from its actual state
            self._restart(t, inp)
        h = self.h
        n_e = inp.get("n_Engine", 0.0)
        n_out = inp.get("n_Output", 0.0)
        n_shaft = (inp.get("n_Shaft1", 0.0), inp.get("n_Shaft2", 0.0))
        t_in = inp.get("T_Engine", 0.0)
        pedal = inp.get("AccelPedal", 0.0) / 100.0
        brake = inp.get("BrakePedal", 0.0) / 100.0
        v = inp.get("v_Vehicle", 0.0)
        running = inp.get("EngineRunning", 0.0) >= 0.5
        targets = [0.0, 0.0]
        self.intervention = (False, 1000.0)
        g = self.gear
        a = shaft_of(g)

        if not running:
            self._open_both(t, force=False)
        elif self.phase in (ShiftPhase.NONE, ShiftPhase.LAUNCH):
            targets = self._drive(t, inp, g, a, n_e, n_shaft, n_out, t_in, pedal, brake, v)
        else:
            targets = self._shift(t, inp, n_e, n_shaft, t_in)

        cmds = []
        for i, c in enumerate(self.k):
            cmds.append(c.update(t, h, targets[i], inp.get(f"p_Cyl{i + 1}", 0.0), inp.get(f"s_C{i + 1}", 0.0)))
        self.targets = targets
        return self._outputs(inp, cmds, self._rail_commands(inp))

    def _restart(self, t: float, inp: Mapping[str, float]) -> None:
        """After a fault, both clutches open: at standstill or crawling launch again in 1st; rolling, re-engage
        the gear the shift map holds at this speed (`_resume`), never one that would over-rev the engine."""
        self._open_both(t, force=True)
        self.t_gear = 0.0
        g = self._resume_gear(self.gear, inp.get("n_Output", 0.0), inp.get("AccelPedal", 0.0) / 100.0)
        self.gear = self.target = g or "1"
        self.stopped = g is None
        self.resuming = g is not None
        if g is not None:
            self.preselect[shaft_of(g)] = g

    def _resume_gear(self, gear: str, n_out: float, pedal: float) -> str | None:
        """The gear the shift map holds at this speed and pedal, walked one step at a time from `gear`; None
        when even 1st would put the engine below `resume_min_rpm` (then it is a launch)."""
        for _ in GEARS:
            nxt = self.map.desired(gear, n_out, pedal, math.inf)
            if nxt == gear:
                break
            gear = nxt
        return gear if self.map.engine_rpm(gear, n_out) >= self.la["resume_min_rpm"] else None

    def _drive(self, t, inp, g, a, n_e, n_shaft, n_out, t_in, pedal, brake, v) -> list[float]:
        targets = [0.0, 0.0]
        b = 1 - a
        # preselect the likely next gear on the idle shaft
        if self.phase is ShiftPhase.NONE and self.closed[a]:
            i = GEARS.index(g)
            nxt = GEARS[min(i + 1, 6)] if pedal > 0.02 else GEARS[max(i - 1, 0)]
            if shaft_of(nxt) == b:
                self.preselect[b] = nxt
        if v < self.la["open_below_kmh"] and brake > 0.05 and pedal < 0.02:
            # stop: clutch open, first gear on shaft 1, second on shaft 2
            self._open_both(t, force=False)
            self.gear = self.target = "1"
            self.preselect = ["1", "2"]
            self.stopped = True
            return targets
        if self.resuming:
            return self._resume(t, inp, g, a, n_e, n_shaft, t_in)
        if self.stopped or self.launching:
            return self._launch(t, inp, n_e, n_shaft, t_in, pedal)
        # in gear, clutch a closed
        if n_e < 950.0 and g == "1":
            self.launching = True
            self.closed[a] = False
            return self._launch(t, inp, n_e, n_shaft, t_in, pedal)
        targets[a] = self._closed_target(t_in)
        if self.k[a].phase is not Phase.ACTIVE:
            self.k[a].request_prefill(t)
        self.t_gear += self.h
        want = self.map.desired(g, n_out, pedal, self.t_gear)
        if n_e < 1000.0 and GEARS.index(g) > 0:
            want = GEARS[GEARS.index(g) - 1]
        if want != g:
            self.target = want
            self.preselect[shaft_of(want)] = want
            self.t_before = max(t_in, 0.0)
            self.off_shaft = a
            self.slip0 = None
            self.shift_up = GEARS.index(want) > GEARS.index(g)
            self._enter(ShiftPhase.PRESELECT, t)
        return targets

    def _launch(self, t, inp, n_e, n_shaft, t_in, pedal) -> list[float]:
        targets = [0.0, 0.0]
        self.gear = self.target = "1"
        if not self._engaged(inp, "1"):
            self.preselect[0] = "1"
            return targets
        self.stopped = False
        self.launching = True
        self.phase = ShiftPhase.LAUNCH
        c = self.k[0]
        if c.phase in (Phase.OPEN, Phase.EMPTYING):
            c.request_prefill(t)
        n_target = self.la["target_rpm_base"] + self.la["target_rpm_slope"] * pedal
        if pedal < 0.02:
            targets[0] = self.la["creep_torque_nm"]
        else:
            targets[0] = max(0.0, inp.get("T_EngineDemand", t_in) + self.la["speed_gain_nm_per_rpm"] * (n_e - n_target))
        if abs(n_e - n_shaft[0]) < self.la["lock_rpm"] and n_e > 900.0 and c.ready:
            self._lock(0, targets, t_in)
        return targets

    def _resume(self, t, inp, g, a, n_e, n_shaft, t_in) -> list[float]:
        """Re-engage gear g at speed: engage it on its shaft, then close its clutch with slip control, which
        pulls the engine to the shaft speed from above or below, and lock when the slip is gone."""
        targets = [0.0, 0.0]
        self.phase = ShiftPhase.LAUNCH
        if not self._engaged(inp, g):
            return targets
        c = self.k[a]
        if c.phase in (Phase.OPEN, Phase.EMPTYING):
            c.request_prefill(t)
        slip = n_e - n_shaft[a]
        targets[a] = max(inp.get("T_EngineDemand", t_in), 0.0) + self.la["speed_gain_nm_per_rpm"] * abs(slip)
        if abs(slip) < self.la["lock_rpm"] and c.ready:
            self._lock(a, targets, t_in)
        return targets

    def _shift(self, t, inp, n_e, n_shaft, t_in) -> list[float]:
        _g, tgt = self.gear, self.target
        a, b = self.off_shaft, shaft_of(tgt)
        up = self.shift_up
        power_on = self.t_before > 15.0
        targets = [0.0, 0.0]
        off, on = self.k[a], self.k[b]
        t_hold = self._closed_target(self.t_before)
        n_on = n_shaft[b]
        if self.phase is ShiftPhase.PRESELECT:
            targets[a] = t_hold
            if self._engaged(inp, tgt):
                on.request_prefill(t)
                self._enter(ShiftPhase.PREFILL, t)
        if self.phase is ShiftPhase.PREFILL:
            targets[a] = t_hold
            if on.ready:
                self._enter(ShiftPhase.TORQUE if up or not power_on else ShiftPhase.INERTIA, t)
                if not up and not power_on:
                    off.request_open(t)
        if self.phase is ShiftPhase.TORQUE:
            alpha = min(1.0, (t - self.t_phase) / self.sh["torque_phase_s"])
            t_ref = max(self.t_before, 10.0)
            if up:
                targets[b] = alpha * t_ref * self.sh["handover_lead"]
                targets[a] = (1.0 - alpha) * t_hold
                # hand over when the on-coming clutch carries the torque (capacity from its position), not by time
                carried = on.char.capacity(inp.get(f"s_C{b + 1}", 0.0))
                late = t - self.t_phase > self.sh["torque_phase_s"] + self.sh["handover_wait_s"]
                if alpha >= 1.0 and (carried >= self.sh["handover_fraction"] * t_ref or late):
                    off.request_open(t)
                    self._enter(ShiftPhase.INERTIA, t)
            else:
                targets[b] = alpha * t_hold + (1 - alpha) * t_ref
                targets[a] = (1.0 - alpha) * t_ref
                if alpha >= 1.0:
                    off.request_open(t)
                    slip = n_e - n_on
                    if abs(slip) < self.sh["sync_rpm"]:
                        self._finish(t)
                    else:  # handed over but not synchronised (a coast down-shift): pull the engine to the shaft
                        boost = self.j_e * abs(slip) * 0.10472 / self.sh["inertia_target_s"]
                        targets[b] = max(targets[b], abs(t_in) + boost)
        if self.phase is ShiftPhase.INERTIA:
            slip = n_e - n_on
            boost = self.j_e * abs(slip) * 0.10472 / self.sh["inertia_target_s"]
            t_ref = max(self.t_before, 10.0)
            if up:
                if self.slip0 is None:
                    self.slip0 = max(slip, 1.0)
                targets[b] = t_ref + boost
                # soft landing: give the engine its torque back as the slip closes, so that locking up
                # does not cut the engine's inertia torque from the output at once
                land = min(max(1.0 - slip / (self.sh["landing_fraction"] * self.slip0), 0.0), 1.0)
                frac = self.sh["intervention_fraction"]
                self.intervention = (True, (frac + (1.0 - frac) * land) * t_ref)
                if abs(slip) < self.sh["sync_rpm"]:  # both signs: an engine dragged below the shaft is not synchronised
                    self._finish(t)
            elif power_on:
                targets[a] = 0.7 * t_ref  # let the engine flare up to the lower gear's speed
                targets[b] = 0.0
                if slip > -self.sh["sync_rpm"]:
                    self._enter(ShiftPhase.TORQUE, t)
            else:
                targets[b] = abs(t_in) + boost
                if abs(slip) < self.sh["sync_rpm"]:
                    self._finish(t)
        if self.phase is ShiftPhase.FINISH:
            targets[b] = self._closed_target(max(t_in, self.t_before))
            # hold FINISH for at least two status cycles so every trace shows it
            if off.phase is Phase.OPEN and t - self.t_phase >= 0.02:
                self.preselect[a] = None
                self.phase = ShiftPhase.NONE
        return targets

    def _finish(self, t: float) -> None:
        b = shaft_of(self.target)
        self.closed = [False, False]
        self.closed[b] = True
        self.gear = self.target
        self.shift_count = (self.shift_count + 1) % 256
        self.t_gear = 0.0
        self._enter(ShiftPhase.FINISH, t)

    def _outputs(self, inp: Mapping[str, float], cmds: list[float], rails: dict[str, float]) -> dict[str, float]:
        iv, limit = self.intervention
        out = {
            "S_CCV1": cmds[0],
            "S_CCV2": cmds[1],
            **rails,
            "TrqIntervReq": float(iv),
            "TrqLimitReq": min(max(limit, 0.0), 1000.0),
            "DitherAmp": self.dither["amplitude"] if self.fault is Fault.NONE else 0.0,
            "DitherFreq": self.dither["frequency_hz"],
            "GearCurrent": GEAR_CODE[self.gear] if self.closed[shaft_of(self.gear)] else 0,
            "GearTarget": GEAR_CODE[self.target],
            "PhaseK1": int(self.k[0].phase),
            "PhaseK2": int(self.k[1].phase),
            "ShiftPhase": int(self.phase),
            "TcuFault": int(self.fault),
            "T_C1_Target": min(self.k[0].target_nm, 1000.0),
            "T_C2_Target": min(self.k[1].target_nm, 1000.0),
            "ShiftCount": self.shift_count,
        }
        return out
