"""The TCU stub: shift sequencing, launch, stop, gear preselection and fail-safe around two clutch controllers.

`Tcu.step(t, inputs, stale)` takes the decoded plant signals (DBC names) and
returns every TCU signal of the DBC.
"""

from __future__ import annotations

import math
import tomllib
from collections.abc import Mapping
from pathlib import Path
from typing import Final

from dbc.values import Gear, ShiftPhase, TcuReaction
from dbc.values import TcuFault as Fault

from .adaptation import (
    RAD_S_PER_RPM,
    ClutchTemperature,
    FrictionLearner,
    InertiaPhaseFriction,
    KissPointLearner,
    load_learnt,
    save_learnt,
)
from .clutch_control import ClutchController, Phase
from .diagnosis import Diagnosis, HalfInputs, half_of
from .shift_strategy import GEARS, ShiftMap

PARAMS = Path(__file__).resolve().parent / "params.toml"
#: gear name -> its code in GearCurrent/GearTarget (the DBC's Gear table)
GEAR_CODE: dict[str, int] = {g.name.removeprefix("G"): int(g) for g in Gear if g is not Gear.INVALID}
RAIL_OF = {"1": (0, -1), "3": (0, 1), "5": (1, -1), "7": (1, 1), "2": (2, -1), "4": (2, 1), "6": (3, -1), "R": (3, 1)}
#: Messages whose loss is a fault: without them the clutches cannot be controlled.
CRITICAL_RX = ("MECH_Clutch", "MECH_Speeds", "ECM_Engine")
X_GA = ("x_GA1", "x_GA2", "x_GA3", "x_GA4")  # rail positions (mm), as received
#: Every signal the TCU reads (checked at start-up against what the DBC says the TCU receives)
INPUTS = (
    *X_GA,
    "p_Supply",
    "p_Red1",
    "p_Red2",
    "AccelPedal",
    "BrakePedal",
    "EngineRunning",
    "T_Engine",
    "T_EngineDemand",
    "T_Oil",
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
P_CYL, S_C, P_RED = ("p_Cyl1", "p_Cyl2"), ("s_C1", "s_C2"), ("p_Red1", "p_Red2")  # per half (0: K1, 1: K2)
#: per shaft (rails 0-1 odd, 2-3 even), its gears in RAIL_OF's order: (gear, rail, direction)
SHAFT_GEARS = tuple(
    tuple((g, rail, float(sign)) for g, (rail, sign) in RAIL_OF.items() if rail // 2 == shaft) for shaft in (0, 1)
)
_SPEED_FAULTS: Final = (Fault.SPEED_SHAFT1, Fault.SPEED_SHAFT2, Fault.SPEED_OUTPUT)
_OPEN: Final = Phase.OPEN
_PREFILL: Final = Phase.PREFILL
_ACTIVE: Final = Phase.ACTIVE
_EMPTYING: Final = Phase.EMPTYING
NO_TORQUE_LIMIT_NM = 1000.0  # TrqLimitReq at the top of its DBC range: no limit


def shaft_of(gear: str) -> int:
    """0 for the odd shaft (K1), 1 for the even shaft (K2)."""
    return 0 if gear in ("1", "3", "5", "7") else 1


def load_tcu_params(path: str | Path | None = None) -> dict:
    with open(path or PARAMS, "rb") as f:
        return tomllib.load(f)


class MovingAverage:
    """The mean of the last n samples (a running sum over a ring buffer)."""

    def __init__(self, n: int) -> None:
        self.buf = [0.0] * n
        self.n = n
        self.i = 0
        self.count = 0
        self.total = 0.0

    def add(self, x: float) -> float:
        self.total += x - self.buf[self.i]
        self.buf[self.i] = x
        self.i = (self.i + 1) % self.n
        if self.count < self.n:
            self.count += 1
        return self.total / self.count


class Reading:
    """One step's inputs from the bus, in the units the calibration uses (read-only by convention: a plain class,
    which compiles to C fields; a frozen dataclass would set each field through object.__setattr__)."""

    __slots__ = (
        "n_engine_rpm",
        "n_output_rpm",
        "n_shaft_rpm",
        "t_engine_nm",
        "t_demand_nm",
        "pedal",
        "brake",
        "v_kmh",
        "engine_running",
    )

    def __init__(self, inp: Mapping[str, float]) -> None:
        t_engine = inp.get("T_Engine", 0.0)
        self.n_engine_rpm: float = inp.get("n_Engine", 0.0)
        self.n_output_rpm: float = inp.get("n_Output", 0.0)
        self.n_shaft_rpm: tuple[float, float] = (inp.get("n_Shaft1", 0.0), inp.get("n_Shaft2", 0.0))
        self.t_engine_nm: float = t_engine
        self.t_demand_nm: float = inp.get("T_EngineDemand", t_engine)  # the driver's demand before interventions
        self.pedal: float = inp.get("AccelPedal", 0.0) / 100.0  # 0..1
        self.brake: float = inp.get("BrakePedal", 0.0) / 100.0  # 0..1
        self.v_kmh: float = inp.get("v_Vehicle", 0.0)
        self.engine_running: bool = inp.get("EngineRunning", 0.0) >= 0.5


class Tcu:
    def __init__(self, params: dict | None = None, h: float | None = None, adapt_path: Path | None = None) -> None:
        prm = params or load_tcu_params()
        self.prm = prm
        self.h = float(prm["task"]["period_s"]) if h is None else h
        self.task_period_s = self.h  # the node steps this model once per task period (hil.runtime.node)
        self.clutches = (ClutchController(prm), ClutchController(prm))
        self.adapt_path = adapt_path
        self.learnt = load_learnt(adapt_path)
        for c, learnt in zip(self.clutches, self.learnt):
            c.set_learnt(learnt.touch_offset_m, learnt.friction_factor)
        ad = prm["adaptation"]
        self.adapt_on = bool(ad["enabled"])
        self.kiss = KissPointLearner(ad)
        self.friction = FrictionLearner(ad, float(prm["engine"]["inertia_kg_m2"]))
        self.inertia_friction = InertiaPhaseFriction(ad, float(prm["engine"]["inertia_kg_m2"]))
        prot = prm["thermal_protection"]
        self.temps = (ClutchTemperature(prot), ClutchTemperature(prot))
        self.protect_on = bool(prot["enabled"])
        self.hot_degc, self.overheat_degc = float(prot["hot_degc"]), float(prot["overheat_degc"])
        self.cool_degc = float(prot["cooled_degc"])
        self.thermal = Fault.NONE
        # crank against each shaft, rpm, averaged over one period of the dual-mass flywheel's ringing (a moving
        # average has a zero there; a first-order low-pass left +-20 rpm of it and claimed FINISH with slip)
        n_avg = max(1, round(float(prm["shift"]["sync_window_s"]) / self.h))
        self.slip_avg = (MovingAverage(n_avg), MovingAverage(n_avg))
        self.sync_time = [0.0, 0.0]  # how long each has been within sync_rpm
        self.hold = False  # HoldReq: the ESC holds the car (an overheated launch clutch stays open)
        self.hill_hold = False  # a launch that rolled back: held until the clutch can hold the car (latched)
        self.map = ShiftMap(prm)
        self.shift_cal = prm["shift"]
        self.launch_cal = prm["launch"]
        self.rail_cal = prm["gear_actuator"]
        self.driver_cal = prm["driver"]
        self.rail_hold_band_mm = float(self.rail_cal["hold_band_mm"])
        self.rail_gain_per_mm = float(self.rail_cal["gain_per_mm"])
        self.j_engine = float(prm["engine"]["inertia_kg_m2"])
        self.dither = prm["dither"]
        self.recover_s = float(prm["faults"]["rx_timeout_recover_s"])
        self.gear = "1"  # gear whose clutch carries (or will carry) the torque
        self.target = "1"
        self.preselect: list[str | None] = ["1", "2"]  # gear wanted on each shaft
        self.phase = ShiftPhase.NONE
        self.t_phase = 0.0
        self.t_gear = 0.0
        self.fault = Fault.NONE
        self.seen_plant = False
        self.t_fresh: float | None = None
        self.t_before = 0.0  # engine torque when the shift began
        self.launching = False
        self.resuming = False  # re-engaging a gear at speed (after a fault, or started while rolling)
        self.closed = [False, False]
        self.releasing: str | None = None  # a gear whose clutch a stop is opening (tcu._gear_current)
        self.targets = [0.0, 0.0]
        self.intervention = (False, NO_TORQUE_LIMIT_NM)
        self.stopped = True
        self.off_shaft = 0
        self.slip0: float | None = None
        self.slip_integral = 0.0  # rpm s over the inertia phase
        self.caught = False  # the crank has reached the on-coming shaft in this inertia phase
        self.s_on = (0.0, 0.0)  # plate positions received this step
        self.shift_up = True
        self.diag = Diagnosis(prm)
        self.diag_cal = prm["diagnosis"]
        self.diag_every = max(1, round(float(self.diag_cal["period_s"]) / self.h))  # steps per diagnosis task
        self._diag_count = 0
        self.rpm_per_kmh = 60.0 / (3.6 * 2.0 * math.pi * float(prm["vehicle"]["wheel_radius_m"]))
        self.vent = [False, False]  # safety valves: a failed half is vented for the rest of the drive
        self.t_vent = -math.inf  # when it was vented: the other clutch closes only once it has drained
        self.t_preselect = -math.inf  # when the idle shaft's preselection last changed
        self.allowed: tuple[str, ...] = GEARS  # gears the TCU may use (limp home, lockouts)
        self.launch_gear = "1"
        self.reaction = TcuReaction.NONE
        self.rail_cmds = {name: 0.0 for name in S_GA}
        # the calibration read every step, as typed attributes (compiled: a C field, not a dict lookup)
        self.brake_on = float(self.driver_cal["brake_on"])
        self.closed_margin = float(self.shift_cal["closed_margin"])
        self.closed_offset_nm = float(self.shift_cal["closed_offset_nm"])
        self.dither_amplitude = float(self.dither["amplitude"])
        self.dither_frequency_hz = float(self.dither["frequency_hz"])
        self.finish_hold_s = float(self.shift_cal["finish_hold_s"])
        self.inertia_target_s = float(self.shift_cal["inertia_target_s"])
        self.launch_lock_rpm = float(self.launch_cal["lock_rpm"])
        self.launch_open_below_kmh = float(self.launch_cal["open_below_kmh"])
        self.launch_relaunch_below_rpm = float(self.launch_cal["relaunch_below_rpm"])
        self.launch_resume_min_rpm = float(self.launch_cal["resume_min_rpm"])
        self.launch_rollback_kmh = float(self.launch_cal["rollback_kmh"])
        self.hold_release_nm = float(self.launch_cal["hold_release_nm"])
        self.launch_speed_gain_nm_per_rpm = float(self.launch_cal["speed_gain_nm_per_rpm"])
        self.lug_down_below_rpm = float(self.shift_cal["lug_down_below_rpm"])
        self.min_reference_torque_nm = float(self.shift_cal["min_reference_torque_nm"])
        self.pedal_on = float(self.driver_cal["pedal_on"])
        self.power_on_above_nm = float(self.shift_cal["power_on_above_nm"])
        self.preselect_hold_s = float(self.shift_cal["preselect_hold_s"])
        self.rail_engaged_mm = float(self.rail_cal["engaged_mm"])
        self.rail_engaged_threshold_mm = float(self.rail_cal["engaged_threshold_mm"])
        self.rail_moving_command = float(self.diag_cal["rail_moving_command"])
        self.rail_neutral_mm = float(self.rail_cal["neutral_mm"])
        self.rail_neutral_stop_mm = float(self.rail_cal["neutral_stop_mm"])
        self.rail_neutral_slow_from_mm = float(self.rail_cal["neutral_slow_from_mm"])
        self.rail_neutral_fast = float(self.rail_cal["neutral_fast_command"])
        self.rail_neutral_slow = float(self.rail_cal["neutral_slow_command"])
        self.sync_hold_s = float(self.shift_cal["sync_hold_s"])
        self.sync_rpm = float(self.shift_cal["sync_rpm"])
        self.torque_limit_nm = float(self.diag_cal["torque_limit_nm"])
        self.vent_settle_s = float(self.diag_cal["vent_settle_s"])

    # -- helpers ------------------------------------------------------------
    def _enter(self, phase: ShiftPhase, t: float) -> None:
        self.phase, self.t_phase = phase, t

    def _engaged(self, inp: Mapping[str, float], gear: str) -> bool:
        rail, sign = RAIL_OF[gear]
        return sign * inp.get(X_GA[rail], 0.0) >= self.rail_engaged_threshold_mm

    def _rail_commands(self, inp: Mapping[str, float]) -> dict[str, float]:
        """Position control of the four rails towards the preselected gear on each shaft (interlock-aware)."""
        want = [0.0, 0.0, 0.0, 0.0]
        x = [inp.get("x_GA1", 0.0), inp.get("x_GA2", 0.0), inp.get("x_GA3", 0.0), inp.get("x_GA4", 0.0)]
        for shaft in (0, 1):
            g = self.preselect[shaft]
            if g is None or self.vent[shaft]:
                continue
            rail, sign = RAIL_OF[g]
            if abs(x[rail ^ 1]) > self.rail_neutral_mm:
                continue  # take the other rail of this shaft to neutral first
            want[rail] = sign * self.rail_engaged_mm
        out = {}
        for i in range(4):
            out[S_GA[i]] = self._rail_command(want[i], x[i])
        return out

    def _rail_command(self, want_mm: float, x_mm: float) -> float:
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
            if left <= self.rail_hold_band_mm:
                return 0.0
            u = self.rail_gain_per_mm * left
            return sign * (1.0 if u > 1.0 else u)
        d = abs(x_mm)
        if d <= self.rail_neutral_stop_mm:
            return 0.0
        u = self.rail_neutral_fast if d > self.rail_neutral_slow_from_mm else self.rail_neutral_slow
        return -u if x_mm > 0.0 else u

    def _closed_target(self, t_in: float) -> float:
        return self.closed_margin * max(t_in, 0.0) + self.closed_offset_nm

    def _sync_boost(self, slip_rpm: float) -> float:
        """Clutch torque beyond the engine's that brings `slip_rpm` to zero in inertia_target_s."""
        return self.j_engine * abs(slip_rpm) * RAD_S_PER_RPM / self.inertia_target_s

    def _open_both(self, t: float, force: bool) -> None:
        """Both clutches open (drained at once if `force`, else through emptying); no launch, resume or shift."""
        if not force and self.closed[shaft_of(self.gear)]:
            self.releasing = self.gear  # GearCurrent says it until its clutch has emptied (the plant still has it)
        for c in self.clutches:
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
        self.hill_hold = False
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
        if stale and any(m in stale for m in CRITICAL_RX):
            if self.seen_plant:
                self.fault = Fault.RX_TIMEOUT
            self.t_fresh = None
            return self._safe_outputs(t, inp)
        if not self.seen_plant:
            if stale:  # (re)started: the restart decides from the rails, speeds and pedal, so all of them first
                return self._safe_outputs(t, inp)
            self.seen_plant = True
            self._restart(t, inp)  # start from the plant's state: a TCU (re)started while the car rolls
        if self.fault is not Fault.NONE:
            if self.t_fresh is None:
                self.t_fresh = t
            if t - self.t_fresh < self.recover_s:
                return self._safe_outputs(t, inp)
            self.fault = Fault.NONE  # plant is back: restart from its actual state
            self._restart(t, inp)
        inp = self._substitute(inp)
        r = Reading(inp)
        if self._diag_count % self.diag_every == 0:  # the monitors run in a slower task of their own
            self._diagnose(t, inp, r)
        self._diag_count += 1
        self._observe(inp, r)
        self.hold = False
        targets = [0.0, 0.0]
        self.intervention = (False, NO_TORQUE_LIMIT_NM)
        if not r.engine_running:
            self._open_both(t, force=False)
        elif self.phase in (ShiftPhase.NONE, ShiftPhase.LAUNCH):
            targets = self._drive(t, inp, r)
        elif r.n_engine_rpm < self.launch_relaunch_below_rpm:
            # the engine is being pulled down mid-shift (the car stops on the brake): abort the shift, both
            # clutches open, and drive off again as a launch rather than stall the engine
            self._open_both(t, force=False)
            self._to_standstill()
        else:
            targets = self._shift(t, inp, r)

        if Fault.SUPPLY_LOW in self.diag.confirmed:  # too little oil for full torque: limit the engine
            iv, limit = self.intervention
            self.intervention = (
                True,
                min(limit, self.torque_limit_nm) if iv else self.torque_limit_nm,
            )
        cmds = []
        for i, c in enumerate(self.clutches):
            if self.vent[i]:  # vented, and its valve told to drain as well: whichever of the two still works
                c.force_open(t)
                targets[i] = 0.0
                c.update(t, self.h, 0.0, inp.get(P_CYL[i], 0.0), inp.get(S_C[i], 0.0))
                cmds.append(-1.0)
                continue
            cmds.append(c.update(t, self.h, targets[i], inp.get(P_CYL[i], 0.0), inp.get(S_C[i], 0.0)))
        self.targets = targets
        self.rail_cmds = self._rail_commands(inp)
        return self._outputs(inp, cmds, self.rail_cmds)

    # -- diagnosis and reactions (tcu_stub/diagnosis.py) --------------------------------------------
    def _substitute(self, inp: Mapping[str, float]) -> Mapping[str, float]:
        """Speed sensors diagnosed as lost are replaced from the others: the output from the ESC's vehicle speed,
        a shaft in gear from the output speed times the gear's ratio."""
        confirmed = self.diag.confirmed
        if not confirmed or not any(f in confirmed for f in _SPEED_FAULTS):
            return inp
        out = dict(inp)
        if Fault.SPEED_OUTPUT in confirmed:
            out["n_Output"] = inp.get("v_Vehicle", 0.0) * self.rpm_per_kmh
        for i, f in enumerate((Fault.SPEED_SHAFT1, Fault.SPEED_SHAFT2)):
            g = self._engaged_gear(inp, i)
            if f in confirmed and g is not None:
                out[f"n_Shaft{i + 1}"] = self.map.engine_rpm(g, out.get("n_Output", 0.0))
        return out

    def _engaged_gear(self, inp: Mapping[str, float], shaft: int) -> str | None:
        threshold = self.rail_engaged_threshold_mm
        for g, rail, sign in SHAFT_GEARS[shaft]:
            if sign * inp.get(X_GA[rail], 0.0) >= threshold:
                return g
        return None

    def _diagnose(self, t: float, inp: Mapping[str, float], r: Reading) -> None:
        halves = []
        for i in (0, 1):
            g = self._engaged_gear(inp, i)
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
        if not self.diag.confirmed:
            return
        failed = self.diag.failed_half()
        allowed = [g for g in GEARS if failed is None or shaft_of(g) != failed]
        for f in self.diag.confirmed:
            if Fault.RAIL1 <= f <= Fault.RAIL4:  # refuse the gears of a rail that does not get there
                rail = int(f) - int(Fault.RAIL1)
                allowed = [g for g in allowed if RAIL_OF[g][0] != rail or g == self.gear]
        if failed is not None and not self.vent[failed]:
            # limp home: vent the failed half (its clutch opens whatever its valve does), drive on the other
            self.vent[failed] = True
            self.t_vent = t
            self.preselect[failed] = None
            self.launch_gear = "2" if failed == 0 else "1"
            self.allowed = tuple(allowed)
            if shaft_of(self.gear) != failed:
                # driving (or launching) on the healthy half: go on; a shift into the failed half is called off
                if ShiftPhase.PRESELECT <= self.phase <= ShiftPhase.FINISH:
                    self.target = self.gear
                    self.phase = ShiftPhase.NONE
                self.t_vent = -math.inf  # nothing to wait for: this clutch already carries
            elif ShiftPhase.TORQUE <= self.phase <= ShiftPhase.FINISH and shaft_of(self.target) != failed:
                # mid-shift out of the failed half: the healthy on-coming clutch already takes the torque, so
                # finish onto it with slip control rather than open it too
                self.gear = self.target
                self.phase = ShiftPhase.NONE
                self.closed = [False, False]
                self.resuming = True
                self.t_vent = -math.inf
            else:
                self._restart(t, inp)
        self.allowed = tuple(allowed)
        forward = [g for g in allowed if g != "R"]
        if self.launch_gear not in allowed and forward:
            # its rail refused (a jam, a failed synchroniser): pull away, and slip at low speed, in the lowest gear
            # left, or the car coasting to a stop in 2nd drags the engine down until it stalls
            self.launch_gear = forward[0]
        self.reaction = self._reaction(failed)

    def _reaction(self, failed: int | None) -> TcuReaction:
        if failed is not None:
            return TcuReaction.LIMP_EVEN if failed == 0 else TcuReaction.LIMP_ODD
        confirmed = self.diag.confirmed
        if Fault.SUPPLY_LOW in confirmed:
            return TcuReaction.TORQUE_LIMIT
        if any(Fault.RAIL1 <= f <= Fault.RAIL4 for f in confirmed):
            return TcuReaction.GEAR_LOCKOUT
        if any(f in confirmed for f in (Fault.SPEED_SHAFT1, Fault.SPEED_SHAFT2, Fault.SPEED_OUTPUT)):
            return TcuReaction.SUBSTITUTE
        return TcuReaction.NONE

    def _fault_code(self) -> Fault:
        """What TcuFault says: a lost bus first, then the diagnosis (the fault reacted to), then the thermal state."""
        if self.fault is not Fault.NONE:
            return self.fault
        failed = self.diag.failed_half()
        for f in self.diag.confirmed:
            if failed is None or half_of(f) == failed:
                return Fault(f)
        return self.thermal

    def _to_standstill(self) -> None:
        """Stopped: the launch gear (1st, or 2nd on the even half in limp home) and the other half's lowest."""
        g = self.launch_gear
        self.gear = self.target = g
        low = {s: next((x for x in self.allowed if shaft_of(x) == s and x != "R"), None) for s in (0, 1)}
        self.preselect = [None if self.vent[0] else low[0], None if self.vent[1] else low[1]]
        self.stopped = True
        self.hill_hold = False

    # -- what the TCU learns and estimates from the bus (tcu_stub/adaptation.py) --------------
    def _observe(self, inp: Mapping[str, float], r: Reading) -> None:
        h = self.h
        oil = inp.get("T_Oil", 80.0)
        alpha = self.friction.engine_acceleration(h, r.n_engine_rpm)
        self.s_on = (inp.get("s_C1", 0.0), inp.get("s_C2", 0.0))
        for i, c in enumerate(self.clutches):
            c.set_oil_temperature(oil)
            raw = r.n_engine_rpm - r.n_shaft_rpm[i]
            near = abs(self.slip_avg[i].add(raw)) < self.sync_rpm
            self.sync_time[i] = self.sync_time[i] + h if near else 0.0
            s = inp.get(S_C[i], 0.0)
            slip = (r.n_engine_rpm - r.n_shaft_rpm[i]) * RAD_S_PER_RPM
            engaging = c.phase is _PREFILL or c.phase is _ACTIVE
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
            if c.phase is _ACTIVE and other_free and learnt.kiss_updates >= 2:
                self.friction.sample(h, r.t_engine_nm, alpha, slip, c.characteristic_at(s), learnt)
            c.set_learnt(learnt.touch_offset_m, learnt.friction_factor)
        self._protect()

    def _protect(self) -> None:
        """Clutch thermal protection from the TCU's own temperature estimate, with hysteresis."""
        if not self.protect_on:
            return
        hottest = max(self.temps[0].temp, self.temps[1].temp)
        if hottest >= self.overheat_degc:
            self.thermal = Fault.CLUTCH_OVERHEAT
        elif hottest >= self.hot_degc and self.thermal is Fault.NONE:
            self.thermal = Fault.CLUTCH_HOT
        elif hottest < self.cool_degc:
            self.thermal = Fault.NONE

    def save_adaptation(self) -> None:
        """Store what was learnt (called once at the end of a run)."""
        if self.adapt_path is not None:
            save_learnt(self.adapt_path, self.learnt)

    def _restart(self, t: float, inp: Mapping[str, float]) -> None:
        """After a fault, both clutches open: at standstill or crawling launch again in 1st; rolling, re-engage
        the gear the shift map holds at this speed (`_resume`), never one that would over-rev the engine."""
        self._open_both(t, force=True)
        self.t_gear = 0.0
        g = self._resume_gear(self.gear, inp.get("n_Output", 0.0), inp.get("AccelPedal", 0.0) / 100.0)
        self.gear = self.target = g or self.launch_gear
        self.stopped = g is None
        self.resuming = g is not None
        if g is not None:
            self.preselect[shaft_of(g)] = g

    def _resume_gear(self, gear: str, n_out: float, pedal: float) -> str | None:
        """The gear the shift map holds at this speed and pedal, walked one step at a time from `gear` through the
        allowed gears; None when even 1st would put the engine below `resume_min_rpm` (then it is a launch)."""
        if not self.allowed:
            return None
        if gear not in self.allowed:
            gear = self.launch_gear
        if gear not in self.allowed:
            # the launch gear refused too (its rail locked out, on the half limp home drives): start from the lowest
            # allowed gear that keeps the engine under the full-pedal up-shift line, never one that over-revs it
            top = self.map.up_base + self.map.up_slope
            fits = [g for g in self.allowed if self.map.engine_rpm(g, n_out) <= top]
            gear = fits[0] if fits else self.allowed[-1]
        for _ in GEARS:
            nxt = self.map.desired(gear, n_out, pedal, math.inf, self.allowed)
            if nxt == gear:
                break
            gear = nxt
        return gear if self.map.engine_rpm(gear, n_out) >= self.launch_resume_min_rpm else None

    def _drive(self, t: float, inp: Mapping[str, float], r: Reading) -> list[float]:
        """Not shifting: stop, launch, resume, or drive in gear and decide the next shift."""
        targets = [0.0, 0.0]
        g = self.gear
        a = shaft_of(g)
        b = 1 - a
        pedal_on = r.pedal > self.pedal_on
        if self.phase is ShiftPhase.NONE and self.closed[a] and g in self.allowed:
            # preselect the likely next gear on the idle shaft
            seq = self.allowed
            i = seq.index(g)
            nxt = seq[min(i + 1, len(seq) - 1)] if pedal_on else seq[max(i - 1, 0)]
            # hold a preselection a while: a pedal that flickers around its threshold must not swing the rail
            # between two gears (every swing synchronises and wears the rings)
            held = t - self.t_preselect < self.preselect_hold_s
            if shaft_of(nxt) == b and not self.vent[b] and nxt != self.preselect[b] and not held:
                self.preselect[b] = nxt
                self.t_preselect = t
        if r.v_kmh < self.launch_open_below_kmh and r.brake > self.brake_on and not pedal_on:
            # stop: clutch open, first gear on shaft 1, second on shaft 2 (or the limp-home half's lowest)
            self._open_both(t, force=False)
            self._to_standstill()
            return targets
        if self.resuming:
            return self._resume(t, inp, r)
        if self.stopped or self.launching:
            return self._launch(t, inp, r)
        # in gear, clutch a closed
        if r.n_engine_rpm < self.launch_relaunch_below_rpm and g == self.launch_gear:
            self.launching = True
            self.closed[a] = False
            return self._launch(t, inp, r)
        targets[a] = self._closed_target(r.t_engine_nm)
        if self.clutches[a].phase is not _ACTIVE:
            self.clutches[a].request_prefill(t)
        self.t_gear += self.h
        want = self.map.desired(g, r.n_output_rpm, r.pedal, self.t_gear, self.allowed)
        # lugging judged from the output speed in this gear: the crank's own speed rings on the dual-mass flywheel
        lugging = self.map.engine_rpm(g, r.n_output_rpm) < self.lug_down_below_rpm
        if lugging and g in self.allowed and self.allowed.index(g) > 0:
            want = self.allowed[self.allowed.index(g) - 1]
        if want != g and shaft_of(want) == a:
            # limp home on one half: no preselection possible, so shift as a manual gearbox does: open the
            # clutch, change the gear on the same shaft, close it again with slip control (_resume)
            self.clutches[a].request_open(t)
            self.closed[a] = False
            self.gear = self.target = want
            self.preselect[a] = want
            self.resuming = True
            self.t_gear = 0.0
            return [0.0, 0.0]
        if want != g:
            self._begin_shift(t, want, a, r.t_engine_nm)
        return targets

    def _begin_shift(self, t: float, want: str, off_shaft: int, t_in: float) -> None:
        self.target = want
        self.preselect[shaft_of(want)] = want
        self.t_before = max(t_in, 0.0)
        self.off_shaft = off_shaft
        self.slip0 = None
        self.shift_up = GEARS.index(want) > GEARS.index(self.gear)
        self._enter(ShiftPhase.PRESELECT, t)

    def _launch(self, t: float, inp: Mapping[str, float], r: Reading) -> list[float]:
        """Slip K1 in 1st (K2 in 2nd in limp home on the even half), holding the engine at a pedal-dependent
        speed, until the shaft catches it."""
        targets = [0.0, 0.0]
        cal = self.launch_cal
        g = self.launch_gear
        a = shaft_of(g)
        self.gear = self.target = g
        if not self._engaged(inp, g) or t - self.t_vent < self.vent_settle_s:
            self.preselect[a] = g
            return targets
        self.stopped = False
        self.launching = True
        self.phase = ShiftPhase.LAUNCH
        c = self.clutches[a]
        if c.phase is _OPEN or c.phase is _EMPTYING:
            c.request_prefill(t)
        if self.thermal is Fault.CLUTCH_OVERHEAT:
            # protection: the clutch opens and stays open until the estimate has cooled, as production DCTs do
            # with an overheated clutch; the ESC holds the car meanwhile (HoldReq), so it does not roll back
            c.request_open(t)
            self.hold = True
            return targets
        n_target = cal["target_rpm_base"] + cal["target_rpm_slope"] * r.pedal
        if self.thermal is Fault.CLUTCH_HOT:  # warning: pull away at the base engine speed (less slip power)
            n_target = cal["target_rpm_base"]
        # hill-start assist: a launch that rolls back (a steep grade, a hot and fading clutch) asks the ESC to hold
        # the car until the clutch (by its own capacity estimate) can hold it, then lets it go; if it rolls back
        # again, it holds again. A flickering request (only while rolling faster than the threshold) let the car
        # roll back over a metre in small steps
        if r.v_kmh < -self.launch_rollback_kmh:
            self.hill_hold = True
        elif self.hill_hold and c.capacity_at(inp.get(S_C[a], 0.0)) >= self.hold_release_nm:
            self.hill_hold = False
        self.hold = self.hill_hold
        if r.pedal < self.pedal_on:
            targets[a] = cal["creep_torque_nm"]
        else:
            targets[a] = max(0.0, r.t_demand_nm + cal["speed_gain_nm_per_rpm"] * (r.n_engine_rpm - n_target))
        slip = r.n_engine_rpm - r.n_shaft_rpm[a]
        if abs(slip) < cal["lock_rpm"] and r.n_engine_rpm > cal["lock_min_rpm"] and c.ready:
            self._lock(a, targets, r.t_engine_nm)
        return targets

    def _resume(self, t: float, inp: Mapping[str, float], r: Reading) -> list[float]:
        """Re-engage the gear at speed: engage it on its shaft, then close its clutch with slip control, which
        pulls the engine to the shaft speed from above or below, and lock when the slip is gone."""
        targets = [0.0, 0.0]
        g = self.gear
        a = shaft_of(g)
        self.phase = ShiftPhase.LAUNCH
        if not self._engaged(inp, g) or t - self.t_vent < self.vent_settle_s:
            # the clutch is open (the gear not in yet, or the failed half still draining: closing this one now
            # would tie the gearbox up): the engine must not flare to the rev limit meanwhile
            self.intervention = (True, 0.0)
            return targets
        c = self.clutches[a]
        if c.phase is _OPEN or c.phase is _EMPTYING:
            c.request_prefill(t)
        slip = r.n_engine_rpm - r.n_shaft_rpm[a]
        targets[a] = max(r.t_demand_nm, 0.0) + self.launch_speed_gain_nm_per_rpm * abs(slip)
        if abs(slip) < self.launch_lock_rpm and c.ready:
            self._lock(a, targets, r.t_engine_nm)
        return targets

    # -- a shift: PRESELECT -> PREFILL -> TORQUE <-> INERTIA -> FINISH -----------
    def _shift(self, t: float, inp: Mapping[str, float], r: Reading) -> list[float]:
        a, b = self.off_shaft, shaft_of(self.target)
        targets = [0.0, 0.0]
        t_hold = self._closed_target(self.t_before)
        if self.phase is ShiftPhase.PRESELECT:
            targets[a] = t_hold
            if self._engaged(inp, self.target):
                self.clutches[b].request_prefill(t)
                self._enter(ShiftPhase.PREFILL, t)
        if self.phase is ShiftPhase.PREFILL:
            targets[a] = t_hold
            self._after_prefill(t, a, b)
        if self.phase is ShiftPhase.TORQUE:
            self._torque_phase(t, inp, r, a, b, t_hold, targets)
        if self.phase is ShiftPhase.INERTIA:
            self._inertia_phase(t, r, a, b, targets)
        if self.phase is ShiftPhase.FINISH:
            targets[b] = self._closed_target(max(r.t_engine_nm, self.t_before))
            # hold FINISH for at least two status cycles so every trace shows it
            if self.clutches[a].phase is _OPEN and t - self.t_phase >= self.finish_hold_s:
                self.preselect[a] = None
                self.phase = ShiftPhase.NONE
        return targets

    def _synchronised(self, shaft: int) -> bool:
        """The on-coming clutch has caught its shaft: the crank's speed (it rings on the dual-mass flywheel
        after a lock-up) low-passed, within sync_rpm of the shaft for sync_hold_s."""
        return self.sync_time[shaft] >= self.sync_hold_s

    def _power_on(self) -> bool:
        return self.t_before > self.power_on_above_nm

    def _reference_torque(self) -> float:
        return max(self.t_before, self.min_reference_torque_nm)

    def _after_prefill(self, t: float, a: int, b: int) -> None:
        """The on-coming clutch is at its touch point: up-shifts and power-on down-shifts hand over torque first;
        a coast down-shift opens the off-going clutch and synchronises first."""
        if not self.clutches[b].ready:
            return
        up, power_on = self.shift_up, self._power_on()
        self._enter(ShiftPhase.TORQUE if up or not power_on else ShiftPhase.INERTIA, t)
        if not up and not power_on:
            self.clutches[a].request_open(t)

    def _torque_phase(
        self, t: float, inp: Mapping[str, float], r: Reading, a: int, b: int, t_hold: float, targets: list[float]
    ) -> None:
        cal = self.shift_cal
        alpha = min(1.0, (t - self.t_phase) / cal["torque_phase_s"])
        t_ref = self._reference_torque()
        on = self.clutches[b]
        if self.shift_up:
            targets[b] = alpha * t_ref * cal["handover_lead"]
            targets[a] = (1.0 - alpha) * t_hold
            # hand over when the on-coming clutch carries the torque (capacity from its position), not by time
            carried = on.capacity_at(inp.get(S_C[b], 0.0))
            late = t - self.t_phase > cal["torque_phase_s"] + cal["handover_wait_s"]
            if alpha >= 1.0 and (carried >= cal["handover_fraction"] * t_ref or late):
                self.clutches[a].request_open(t)
                self._enter(ShiftPhase.INERTIA, t)
            return
        if self._power_on():
            # a power-on down-shift (synchronised by the flare before this phase) hands over the torque the engine
            # gives now: a driver who pressed on during the flare (WLTC 5->4: 19 Nm at the request, 68 Nm at the
            # hand-over) made a ramp to the request's torque re-slip the clutch. A coast down-shift still has to pull
            # the engine up: clamping it to a rising torque yanked it and rang the crank for longer than a claim may lag
            t_ref = max(t_ref, r.t_engine_nm)
            t_hold = max(t_hold, self._closed_target(r.t_engine_nm))
        targets[b] = alpha * t_hold + (1 - alpha) * t_ref
        targets[a] = (1.0 - alpha) * t_ref
        if alpha >= 1.0:
            self.clutches[a].request_open(t)
            slip = r.n_engine_rpm - r.n_shaft_rpm[b]
            if self._synchronised(b):
                self._finish(t)
            else:  # handed over but not synchronised (a coast down-shift): pull the engine to the shaft
                targets[b] = max(targets[b], abs(r.t_engine_nm) + self._sync_boost(slip))
                self._clamp_near_sync(b, r, targets)

    def _inertia_phase(self, t: float, r: Reading, a: int, b: int, targets: list[float]) -> None:
        cal = self.shift_cal
        slip = r.n_engine_rpm - r.n_shaft_rpm[b]
        boost = self._sync_boost(slip)
        # at least what the engine itself pulls or drags: in a coast up-shift (engine torque below zero) a clutch
        # asked for less lets the engine fall below the shaft as the boost fades, and it crosses the sync band
        t_ref = max(self._reference_torque(), abs(r.t_engine_nm))
        if self.shift_up:
            if self.slip0 is None:
                self.slip0 = max(slip, 1.0)
                self.slip_integral = 0.0
                self.inertia_friction.reset()
                self.caught = False
            # the impulse balance holds only while the clutch slips: from the first time the crank reaches the
            # shaft the clutch may be locked (capacity above what it carries) while the sync check still averages
            self.caught = self.caught or slip <= self.sync_rpm
            if self.adapt_on and self.learnt[b].kiss_updates >= 2 and not self.caught:
                s_on = self.s_on[b]
                self.inertia_friction.sample(
                    self.h, r.t_engine_nm, r.n_engine_rpm * RAD_S_PER_RPM, self.clutches[b].characteristic_at(s_on)
                )
            # closed loop on what the slip does: a clutch that carries less than believed (friction not yet
            # learnt, a glazed lining) is asked for more the longer the slip stays
            self.slip_integral += abs(slip) * self.h
            # soft landing: give the engine its torque back as the slip closes, so that locking up
            # does not cut the engine's inertia torque from the output at once; the clutch takes a reserve
            # for its own capacity error meanwhile, or the returning torque makes it slip again after sync
            land = min(max(1.0 - slip / (cal["landing_fraction"] * self.slip0), 0.0), 1.0)
            reserve = land * cal["landing_reserve"] * t_ref
            targets[b] = t_ref + boost + reserve + cal["inertia_integral_nm_per_rpm_s"] * self.slip_integral
            frac = cal["intervention_fraction"]
            self.intervention = (True, (frac + (1.0 - frac) * land) * t_ref)
            self._clamp_near_sync(b, r, targets)
            if self._synchronised(b):  # both signs: an engine dragged below the shaft is not synchronised
                self._finish(t)
        elif self._power_on():
            targets[a] = cal["flare_hold_fraction"] * t_ref  # let the engine flare up to the lower gear's speed
            targets[b] = 0.0
            if slip > -cal["sync_rpm"]:
                self._enter(ShiftPhase.TORQUE, t)
        else:
            targets[b] = abs(r.t_engine_nm) + boost
            self._clamp_near_sync(b, r, targets)
            if self._synchronised(b):
                self._finish(t)

    def _clamp_near_sync(self, b: int, r: Reading, targets: list[float]) -> None:
        """Once the slip is in the sync band, the on-coming clutch is clamped as FINISH would clamp it: asked for
        only the engine's torque plus a fading boost, it let the engine slip again (a torque rise, the flywheel's
        ringing) between the plant's synchronisation and the claim."""
        if self.sync_time[b] > 0.0:
            targets[b] = max(targets[b], self._closed_target(max(r.t_engine_nm, self.t_before)))

    def _finish(self, t: float) -> None:
        b = shaft_of(self.target)
        if self.phase is ShiftPhase.INERTIA and self.shift_up and self.adapt_on:
            learnt = self.learnt[b]
            self.inertia_friction.finish(learnt)
            self.clutches[b].set_learnt(learnt.touch_offset_m, learnt.friction_factor)
        self.closed = [False, False]
        self.closed[b] = True
        self.gear = self.target
        self.t_gear = 0.0
        self._enter(ShiftPhase.FINISH, t)

    def _gear_current(self) -> int:
        """The gear whose clutch carries: the current gear's if closed, else a released gear's while its clutch is
        still emptying (a stop opens it: the plant drives through it until then), else neutral."""
        if self.closed[shaft_of(self.gear)]:
            return GEAR_CODE[self.gear]
        r = self.releasing
        if r is not None and self.clutches[shaft_of(r)].phase is _EMPTYING:
            return GEAR_CODE[r]
        self.releasing = None
        return 0

    def _outputs(self, inp: Mapping[str, float], cmds: list[float], rails: dict[str, float]) -> dict[str, float]:
        iv, limit = self.intervention
        k1, k2 = self.clutches
        out = {
            "S_CCV1": cmds[0],
            "S_CCV2": cmds[1],
            "S_GA1": rails["S_GA1"],
            "S_GA2": rails["S_GA2"],
            "S_GA3": rails["S_GA3"],
            "S_GA4": rails["S_GA4"],
            "TrqIntervReq": float(iv),
            "HoldReq": float(self.hold),
            "TrqLimitReq": min(max(limit, 0.0), NO_TORQUE_LIMIT_NM),
            "DitherAmp": self.dither_amplitude if self.fault is Fault.NONE else 0.0,
            "DitherFreq": self.dither_frequency_hz,
            "GearCurrent": self._gear_current(),
            "GearTarget": GEAR_CODE[self.target],
            "PhaseK1": int(k1.phase),
            "PhaseK2": int(k2.phase),
            "ShiftPhase": int(self.phase),
            "TcuFault": int(self._fault_code()),
            "TcuReaction": int(self.reaction),
            "T_C1_Target": min(k1.target_nm, 1000.0),
            "T_C2_Target": min(k2.target_nm, 1000.0),
            "SafetyValve1": float(self.vent[0]),
            "SafetyValve2": float(self.vent[1]),
        }
        return out
