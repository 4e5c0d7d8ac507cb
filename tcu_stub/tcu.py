"""The TCU stub: a drive-mode state machine (drive_state.py) around two clutch controllers.

`Tcu.step(t, inputs, stale)` takes the decoded plant signals (DBC names) and returns every TCU signal of the DBC.
Each step runs the part of its mode: SAFE here (the fail-safe), STANDSTILL/LAUNCH/RESUME in launch.py, DRIVE here
(stop, preselection, the shift map), SHIFT in shift_sequence.py; the monitors (diagnosis.py) in a slower task,
and what a confirmed fault changes in limp_home.py. Its calibration is calibration.py's typed sections.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from pathlib import Path
from typing import Final

from dbc.values import Gear
from dbc.values import TcuFault as Fault

from .adaptation import (
    RAD_S_PER_RPM,
    ClutchTemperature,
    FrictionLearner,
    KissPointLearner,
    load_learnt,
    save_learnt,
)
from .calibration import Calibration, calibration, load_tcu_params
from .clutch_control import ClutchController, Phase
from .diagnosis import Diagnosis, HalfInputs
from .drive_state import NO_TORQUE_LIMIT_NM, DriveMode, DriveState
from .launch import Launch
from .limp_home import LimpHome
from .rails import S_GA, GearLayout, RailControl
from .reading import CRITICAL_RX, INPUTS, P_CYL, P_RED, S_C, Reading
from .shift_sequence import ShiftSequence
from .shift_strategy import ShiftMap

__all__ = ["INPUTS", "Tcu", "load_tcu_params"]  # INPUTS: what the node checks against the DBC (hil.runtime.node)
# enum members as module constants (Final: statics in compiled code, not a lookup of the enum class and its
# member at each use; docs/compiled.md)
_MODE_DRIVE: Final = DriveMode.DRIVE
_MODE_LAUNCH: Final = DriveMode.LAUNCH
_MODE_RESUME: Final = DriveMode.RESUME
_MODE_SAFE: Final = DriveMode.SAFE
_MODE_SHIFT: Final = DriveMode.SHIFT
_MODE_STANDSTILL: Final = DriveMode.STANDSTILL
_F_CLUTCH_HOT: Final = Fault.CLUTCH_HOT
_F_CLUTCH_OVERHEAT: Final = Fault.CLUTCH_OVERHEAT
_F_NONE: Final = Fault.NONE
_F_RX_TIMEOUT: Final = Fault.RX_TIMEOUT
_F_SUPPLY_LOW: Final = Fault.SUPPLY_LOW
_PH_ACTIVE: Final = Phase.ACTIVE
_PH_EMPTYING: Final = Phase.EMPTYING
_PH_PREFILL: Final = Phase.PREFILL
#: gear name -> its code in GearCurrent/GearTarget (the DBC's Gear table)
GEAR_CODE: Final[dict[str, int]] = {g.name.removeprefix("G"): int(g) for g in Gear if g is not Gear.INVALID}


class Tcu:
    def __init__(
        self, params: dict | Calibration | None = None, h: float | None = None, adapt_path: Path | None = None
    ) -> None:
        cal = calibration(params if params is not None else load_tcu_params())
        self.cal = cal
        self.h = cal.task.period_s if h is None else h
        self.task_period_s = self.h  # the node steps this model once per task period (hil.runtime.node)
        self.layout = GearLayout(cal)
        self.rails = RailControl(cal, self.layout)
        self.state = DriveState(cal, self.layout)
        self.clutches = (ClutchController(cal), ClutchController(cal))
        self.adapt_path = adapt_path
        self.learnt = load_learnt(adapt_path)
        for c, learnt in zip(self.clutches, self.learnt):
            c.set_learnt(learnt.touch_offset_m, learnt.friction_factor)
        self.adapt_on = cal.adaptation.enabled
        self.kiss = KissPointLearner(cal.adaptation)
        self.friction = FrictionLearner(cal.adaptation, cal.engine.inertia_kg_m2)
        prot = cal.thermal_protection
        self.temps = (ClutchTemperature(prot), ClutchTemperature(prot))
        self.protect_on = prot.enabled
        self.thermal = _F_NONE
        self.map = ShiftMap(cal)
        self.launch = Launch(cal, self.state, self.clutches, self.rails)
        self.shift = ShiftSequence(cal, self.h, self.state, self.clutches, self.rails, self.learnt)
        self.diag = Diagnosis(cal)
        self.limp = LimpHome(cal, self.state, self.diag, self.rails, self.shift, self.map)
        self.diag_every = max(1, round(cal.diagnosis.period_s / self.h))  # steps per diagnosis task
        self._diag_count = 0
        self.fault = _F_NONE  # a lost critical input (RX_TIMEOUT) until the plant has been back recover_s
        self._out: dict[str, float] = {}  # the outputs, the same dict each step (_outputs)
        self.seen_plant = False
        self.t_fresh: float | None = None
        self.targets = [0.0, 0.0]
        self.rail_cmds = {name: 0.0 for name in S_GA}
        # the calibration read every step, as typed attributes (compiled: a C field each)
        self.recover_s = cal.faults.rx_timeout_recover_s
        self.brake_on = cal.driver.brake_on
        self.pedal_on = cal.driver.pedal_on
        self.dither_amplitude = cal.dither.amplitude
        self.dither_frequency_hz = cal.dither.frequency_hz
        self.open_below_kmh = cal.launch.open_below_kmh
        self.relaunch_below_rpm = cal.launch.relaunch_below_rpm
        self.resume_min_rpm = cal.launch.resume_min_rpm
        self.lug_down_below_rpm = cal.shift.lug_down_below_rpm
        self.preselect_hold_s = cal.shift.preselect_hold_s
        self.rail_moving_command = cal.diagnosis.rail_moving_command
        self.torque_limit_nm = cal.diagnosis.torque_limit_nm
        self.hot_degc = prot.hot_degc
        self.overheat_degc = prot.overheat_degc
        self.cool_degc = prot.cooled_degc

    @property
    def mode(self) -> DriveMode:
        return self.state.mode

    # -- main step ----------------------------------------------------------
    def step(self, t: float, inputs: Mapping[str, float], stale: frozenset[str] = frozenset()) -> dict[str, float]:
        # a dict from here on: compiled code reads a dict natively, any other Mapping through a Python method call
        inp: dict[str, float] = inputs if isinstance(inputs, dict) else dict(inputs)
        if stale and any(m in stale for m in CRITICAL_RX):
            if self.seen_plant:
                self.fault = _F_RX_TIMEOUT
            self.t_fresh = None
            return self._safe_outputs(t, inp)
        if not self.seen_plant:
            if stale:  # (re)started: the restart decides from the rails, speeds and pedal, so all of them first
                return self._safe_outputs(t, inp)
            self.seen_plant = True
            self._restart(t, inp)  # start from the plant's state: a TCU (re)started while the car rolls
        if self.fault is not _F_NONE:
            if self.t_fresh is None:
                self.t_fresh = t
            if t - self.t_fresh < self.recover_s:
                return self._safe_outputs(t, inp)
            self.fault = _F_NONE  # plant is back: restart from its actual state
            self._restart(t, inp)
        inp = self.limp.substitute(inp)
        r = Reading(inp)
        if self._diag_count % self.diag_every == 0:  # the monitors run in a slower task of their own
            self._diagnose(t, inp, r)
        self._diag_count += 1
        self._observe(inp, r)
        targets = self._run_mode(t, inp, r)
        s = self.state
        if _F_SUPPLY_LOW in self.diag.confirmed:  # too little oil for full torque: limit the engine
            iv, limit = s.intervention
            s.intervention = (True, min(limit, self.torque_limit_nm) if iv else self.torque_limit_nm)
        cmds = []
        for i, c in enumerate(self.clutches):
            if s.vent[i]:  # vented, and its valve told to drain as well: whichever of the two still works
                c.force_open(t)
                targets[i] = 0.0
                c.update(t, self.h, 0.0, inp.get(P_CYL[i], 0.0), inp.get(S_C[i], 0.0))
                cmds.append(-1.0)
                continue
            cmds.append(c.update(t, self.h, targets[i], inp.get(P_CYL[i], 0.0), inp.get(S_C[i], 0.0)))
        self.targets = targets
        self.rail_cmds = self.rails.commands(inp, s.preselect, s.vent)
        return self._outputs(cmds, self.rail_cmds)

    def _run_mode(self, t: float, inp: dict[str, float], r: Reading) -> list[float]:
        """The clutch torque targets of this step, from the part that runs the mode the step starts in."""
        s = self.state
        s.hold = False
        s.intervention = (False, NO_TORQUE_LIMIT_NM)
        if not r.engine_running:
            self._open_both(t, force=False)
            return [0.0, 0.0]
        if s.mode is not _MODE_SHIFT:
            return self._drive(t, inp, r)
        if r.n_engine_rpm < self.relaunch_below_rpm:
            # the engine is being pulled down mid-shift (the car stops on the brake): abort the shift, both
            # clutches open, and drive off again as a launch rather than stall the engine
            self._open_both(t, force=False)
            self._to_standstill()
            return [0.0, 0.0]
        return self.shift.step(t, inp, r)

    def _drive(self, t: float, inp: dict[str, float], r: Reading) -> list[float]:
        """Not shifting: stop, launch, resume, or drive in gear and decide the next shift."""
        s = self.state
        g = s.gear
        a = self.layout.shaft_of(g)
        pedal_on = r.pedal > self.pedal_on
        if s.mode is _MODE_DRIVE and s.closed[a] and g in s.allowed:
            self._preselect_next(t, g, 1 - a, pedal_on)
        if r.v_kmh < self.open_below_kmh and r.brake > self.brake_on and not pedal_on:
            # stop: clutch open, first gear on shaft 1, second on shaft 2 (or the limp-home half's lowest)
            self._open_both(t, force=False)
            self._to_standstill()
            return [0.0, 0.0]
        if s.mode is _MODE_RESUME:
            return self.launch.resume(t, inp, r)
        if s.mode is _MODE_STANDSTILL or s.mode is _MODE_LAUNCH:
            return self.launch.launch(t, inp, r, self.thermal)
        # in gear, clutch a closed
        if r.n_engine_rpm < self.relaunch_below_rpm and g == s.launch_gear:
            s.mode = _MODE_LAUNCH
            s.closed[a] = False
            return self.launch.launch(t, inp, r, self.thermal)
        return self._in_gear(t, r, g, a)

    def _preselect_next(self, t: float, g: str, b: int, pedal_on: bool) -> None:
        """Preselect the likely next gear on the idle shaft `b`."""
        s = self.state
        seq = s.allowed
        i = seq.index(g)
        nxt = seq[min(i + 1, len(seq) - 1)] if pedal_on else seq[max(i - 1, 0)]
        # hold a preselection a while: a pedal that flickers around its threshold must not swing the rail
        # between two gears (every swing synchronises and wears the rings)
        held = t - s.t_preselect < self.preselect_hold_s
        if self.layout.shaft_of(nxt) == b and not s.vent[b] and nxt != s.preselect[b] and not held:
            s.preselect[b] = nxt
            s.t_preselect = t

    def _in_gear(self, t: float, r: Reading, g: str, a: int) -> list[float]:
        """Driving in `g` on shaft `a`: its clutch closed, and the next gear from the shift map (or lugging)."""
        s = self.state
        targets = [0.0, 0.0]
        targets[a] = s.closed_target(r.t_engine_nm)
        if self.clutches[a].phase is not _PH_ACTIVE:
            self.clutches[a].request_prefill(t)
        s.t_gear += self.h
        want = self.map.desired(g, r.n_output_rpm, r.pedal, s.t_gear, s.allowed)
        # lugging judged from the output speed in this gear: the crank's own speed rings on the dual-mass flywheel
        lugging = self.map.engine_rpm(g, r.n_output_rpm) < self.lug_down_below_rpm
        if lugging and g in s.allowed and s.allowed.index(g) > 0:
            want = s.allowed[s.allowed.index(g) - 1]
        if want != g and self.layout.shaft_of(want) == a:
            # limp home on one half: no preselection possible, so shift as a manual gearbox does: open the
            # clutch, change the gear on the same shaft, close it again with slip control (RESUME)
            self.clutches[a].request_open(t)
            s.closed[a] = False
            s.gear = s.target = want
            s.preselect[a] = want
            s.mode = _MODE_RESUME
            s.t_gear = 0.0
            return [0.0, 0.0]
        if want != g:
            self.shift.begin(t, want, r.t_engine_nm)
        return targets

    # -- mode changes ---------------------------------------------------------
    def _open_both(self, t: float, force: bool) -> None:
        """Both clutches open (drained at once if `force`, else through emptying); no launch, resume or shift."""
        s = self.state
        if not force and s.closed[self.layout.shaft_of(s.gear)]:
            s.releasing = s.gear  # GearCurrent says it until its clutch has emptied (the plant still has it)
        for c in self.clutches:
            if force:
                c.force_open(t)
            else:
                c.request_open(t)
        s.closed = [False, False]
        s.mode = _MODE_STANDSTILL if s.mode is _MODE_STANDSTILL else _MODE_DRIVE
        self.shift.call_off()

    def _to_standstill(self) -> None:
        """Stopped: the launch gear (1st, or 2nd on the even half in limp home) and the other half's lowest."""
        s = self.state
        g = s.launch_gear
        s.gear = s.target = g
        shaft_of = self.layout.shaft_of
        low = {h: next((x for x in s.allowed if shaft_of(x) == h and x != "R"), None) for h in (0, 1)}
        s.preselect = [None if s.vent[0] else low[0], None if s.vent[1] else low[1]]
        s.mode = _MODE_STANDSTILL
        s.hill_hold = False

    def _safe_outputs(self, t: float, inp: dict[str, float]) -> dict[str, float]:
        self._open_both(t, force=True)
        self.state.mode = _MODE_SAFE
        # ask the engine to hold its speed against the open clutches rather than flare to the rev limit
        self.state.intervention = (True, 0.0)
        return self._outputs([-1.0, -1.0], {name: 0.0 for name in S_GA})

    def _restart(self, t: float, inp: dict[str, float]) -> None:
        """After a fault, both clutches open: at standstill or crawling launch again in 1st; rolling, re-engage
        the gear the shift map holds at this speed (RESUME), never one that would over-rev the engine."""
        s = self.state
        self._open_both(t, force=True)
        s.t_gear = 0.0
        g = self._resume_gear(s.gear, inp.get("n_Output", 0.0), inp.get("AccelPedal", 0.0) / 100.0)
        s.gear = s.target = g or s.launch_gear
        s.mode = _MODE_STANDSTILL if g is None else _MODE_RESUME
        if g is not None:
            s.preselect[self.layout.shaft_of(g)] = g

    def _resume_gear(self, gear: str, n_out: float, pedal: float) -> str | None:
        """The gear the shift map holds at this speed and pedal, walked one step at a time from `gear` through the
        allowed gears; None when even 1st would put the engine below `resume_min_rpm` (then it is a launch)."""
        s = self.state
        if not s.allowed:
            return None
        if gear not in s.allowed:
            gear = s.launch_gear
        if gear not in s.allowed:
            # the launch gear refused too (its rail locked out, on the half limp home drives): start from the lowest
            # allowed gear that keeps the engine under the full-pedal up-shift line, never one that over-revs it
            top = self.map.up_base + self.map.up_slope
            fits = [g for g in s.allowed if self.map.engine_rpm(g, n_out) <= top]
            gear = fits[0] if fits else s.allowed[-1]
        for _ in self.layout.forward:
            nxt = self.map.desired(gear, n_out, pedal, math.inf, s.allowed)
            if nxt == gear:
                break
            gear = nxt
        return gear if self.map.engine_rpm(gear, n_out) >= self.resume_min_rpm else None

    # -- diagnosis (tcu_stub/diagnosis.py) and its reactions (tcu_stub/limp_home.py) -------------------------
    def _diagnose(self, t: float, inp: dict[str, float], r: Reading) -> None:
        halves = []
        for i in (0, 1):
            g = self.rails.engaged_gear(inp, i)
            halves.append(
                HalfInputs(
                    p_cyl=inp.get(P_CYL[i], 0.0),
                    s_c=inp.get(S_C[i], 0.0),
                    p_red=inp.get(P_RED[i], 0.0),
                    n_shaft=r.n_shaft_rpm[i],
                    gear_engaged=g is not None,
                    n_shaft_expected=self.map.engine_rpm(g, r.n_output_rpm) if g is not None else 0.0,
                )
            )
        moving = self.rail_moving_command
        cmds = self.rail_cmds
        self.diag.update(
            self.h * self.diag_every,
            self.clutches,
            (halves[0], halves[1]),
            inp.get("p_Supply", 0.0),
            r.v_kmh,
            r.n_output_rpm,
            (
                abs(cmds["S_GA1"]) > moving,
                abs(cmds["S_GA2"]) > moving,
                abs(cmds["S_GA3"]) > moving,
                abs(cmds["S_GA4"]) > moving,
            ),
            (inp.get("x_GA1", 0.0), inp.get("x_GA2", 0.0), inp.get("x_GA3", 0.0), inp.get("x_GA4", 0.0)),
        )
        if self.diag.confirmed and self.limp.react(t):
            self._restart(t, inp)

    # -- what the TCU learns and estimates from the bus (tcu_stub/adaptation.py) --------------
    def _observe(self, inp: dict[str, float], r: Reading) -> None:
        h = self.h
        oil = inp.get("T_Oil", 80.0)
        alpha = self.friction.engine_acceleration(h, r.n_engine_rpm)
        self.shift.observe(r, (inp.get("s_C1", 0.0), inp.get("s_C2", 0.0)))
        for i, c in enumerate(self.clutches):
            c.set_oil_temperature(oil)
            s = inp.get(S_C[i], 0.0)
            slip = (r.n_engine_rpm - r.n_shaft_rpm[i]) * RAD_S_PER_RPM
            engaging = c.phase is _PH_PREFILL or c.phase is _PH_ACTIVE
            power = c.capacity_at(s) * abs(slip) if engaging else 0.0
            self.temps[i].step(h, power, oil)
            if not self.adapt_on or not engaging:
                continue
            learnt = self.learnt[i]
            if c.fill_rest is not None:
                self.kiss.update(c.fill_rest, c.s_touch_cal, learnt)
                c.fill_rest = None
            # friction only once the kiss point has been seen (a wrong touch point would be taken for friction),
            # and with the other clutch carrying nothing (open, or emptied past its kiss point)
            other = self.clutches[1 - i]
            other_free = other.capacity_at(inp.get(S_C[1 - i], 0.0)) < self.friction.other_open_nm
            if c.phase is _PH_ACTIVE and other_free and learnt.kiss_updates >= 2:
                self.friction.sample(h, r.t_engine_nm, alpha, slip, c.characteristic_at(s), learnt)
            c.set_learnt(learnt.touch_offset_m, learnt.friction_factor)
        self._protect()

    def _protect(self) -> None:
        """Clutch thermal protection from the TCU's own temperature estimate, with hysteresis."""
        if not self.protect_on:
            return
        hottest = max(self.temps[0].temp, self.temps[1].temp)
        if hottest >= self.overheat_degc:
            self.thermal = _F_CLUTCH_OVERHEAT
        elif hottest >= self.hot_degc and self.thermal is _F_NONE:
            self.thermal = _F_CLUTCH_HOT
        elif hottest < self.cool_degc:
            self.thermal = _F_NONE

    def save_adaptation(self) -> None:
        """Store what was learnt (called once at the end of a run)."""
        if self.adapt_path is not None:
            save_learnt(self.adapt_path, self.learnt)

    # -- what goes on the bus ------------------------------------------------
    def _gear_current(self) -> int:
        """The gear whose clutch carries: the current gear's if closed, else a released gear's while its clutch is
        still emptying (a stop opens it: the plant drives through it until then), else neutral."""
        s = self.state
        if s.closed[self.layout.shaft_of(s.gear)]:
            return GEAR_CODE[s.gear]
        rel = s.releasing
        if rel is not None and self.clutches[self.layout.shaft_of(rel)].phase is _PH_EMPTYING:
            return GEAR_CODE[rel]
        s.releasing = None
        return 0

    def _outputs(self, cmds: list[float], rails: dict[str, float]) -> dict[str, float]:
        s = self.state
        iv, limit = s.intervention
        k1, k2 = self.clutches
        # written into the same dict each step (every key, the same order), as the plant does; clamps by comparison
        out = self._out
        out["S_CCV1"] = cmds[0]
        out["S_CCV2"] = cmds[1]
        out["S_GA1"] = rails["S_GA1"]
        out["S_GA2"] = rails["S_GA2"]
        out["S_GA3"] = rails["S_GA3"]
        out["S_GA4"] = rails["S_GA4"]
        out["TrqIntervReq"] = float(iv)
        out["HoldReq"] = float(s.hold)
        out["TrqLimitReq"] = NO_TORQUE_LIMIT_NM if limit > NO_TORQUE_LIMIT_NM else (0.0 if limit < 0.0 else limit)
        out["DitherAmp"] = self.dither_amplitude if self.fault is _F_NONE else 0.0
        out["DitherFreq"] = self.dither_frequency_hz
        out["GearCurrent"] = self._gear_current()
        out["GearTarget"] = GEAR_CODE[s.target]
        out["PhaseK1"] = int(k1.phase)
        out["PhaseK2"] = int(k2.phase)
        out["ShiftPhase"] = int(s.bus_phase(self.shift.phase))
        out["TcuFault"] = int(self.limp.fault_code(self.fault, self.thermal))
        out["TcuReaction"] = int(self.limp.reaction)
        out["T_C1_Target"] = 1000.0 if k1.target_nm > 1000.0 else k1.target_nm
        out["T_C2_Target"] = 1000.0 if k2.target_nm > 1000.0 else k2.target_nm
        out["SafetyValve1"] = float(s.vent[0])
        out["SafetyValve2"] = float(s.vent[1])
        return out
