"""The whole plant: hydraulics, clutches, gear actuators, driveline, engine, vehicle and driver.

`Plant.step(t, inputs, stale)` takes the decoded TCU signals (names from the
DBC) and returns every plant-side signal of the DBC. Pure: no CAN, no clock.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Final

import numpy as np

from dbc.values import E_SLIP_WRAP, FaultKind, Gear

from .clutch import HydromechanicalClutch, IdealClutch
from .driveline import GROUND, OUT, S1, S2, Driveline, E, Link, P, W
from .driver import Driver
from .engine import RPM_PER_RAD_S, Engine
from .engine_ecu import TorqueEstimate
from .faults import Fault, FaultError
from .friction import LiningFriction
from .gear_actuators import GearActuators
from .gearbox_thermal import GearboxCase
from .hydraulics import Orifice, ReducingValve, Supply, laminar_transition_pa, passage_resistance
from .oil import Oil, viscosity
from .params import load_params
from .scenario import Scenario, load_scenario
from .thermal import ClutchThermal
from .vehicle import Vehicle

#: the gear actuators' gear name (None: neutral) -> its code in GearEngaged1/2 (the DBC's Gear table)
GEAR_CODE: dict[str | None, int] = {
    None: int(Gear.N),
    "R": int(Gear.R),
    **{str(i): int(Gear[f"G{i}"]) for i in range(1, 8)},
}
_RAIL_SIGNALS = ("x_GA1", "x_GA2", "x_GA3", "x_GA4")
_INPUTS = ("S_CCV1", "S_CCV2", "S_GA1", "S_GA2", "S_GA3", "S_GA4")
_GA_INPUTS: Final[tuple[str, ...]] = _INPUTS[2:]
#: Every signal the plant reads (checked at start-up against what the DBC says MECH/ECM/ESC/HIL receive)
INPUTS = (*_INPUTS, "DitherAmp", "DitherFreq", "TrqIntervReq", "TrqLimitReq", "HoldReq", "SafetyValve1", "SafetyValve2")
P_CYL_FULL_SCALE_BAR = 40.95  # what an open-circuit pressure sensor reads: the top of p_Cyl's range in the DBC
_SENSOR_KINDS = frozenset(
    {
        FaultKind.PRESSURE_OFFSET,
        FaultKind.PRESSURE_DRIFT,
        FaultKind.PRESSURE_STUCK,
        FaultKind.PRESSURE_NOISE,
        FaultKind.PRESSURE_OUT_OF_RANGE,
        FaultKind.POSITION_STUCK,
        FaultKind.POSITION_LOST,
        FaultKind.SPEED_DROPOUT,
    }
)
_SPEED_SIGNALS = ("n_Shaft1", "n_Shaft2", "n_Output")
#: the plant's outputs in groups, each written by one part of Plant._outputs: a node asks each step only for the
#: groups of the frames due until its next step (hil.runtime.node); the others keep their last values. The clutch
#: sensors are written every step: the fastest frame, and what a stuck-sensor fault holds from the step before.
OUTPUT_GROUPS: Final[tuple[tuple[str, ...], ...]] = (
    ("p_Cyl1", "p_Cyl2", "s_C1", "s_C2"),
    _SPEED_SIGNALS,
    ("EngineRunning", "TrqIntervActive", "n_Engine", "T_Engine", "T_EngineDemand"),
    ("Ignition", "AccelPedal", "Throttle"),
    ("BrakeActive", "BrakePedal", "v_Vehicle"),
    ("PumpOn", "p_Supply", "p_Red1", "p_Red2", "T_Oil"),
    ("T_C1_Cap", "T_C2_Cap", "T_Output", "a_Vehicle", "GearEngaged1", "GearEngaged2"),
    ("E_Slip1", "E_Slip2", "T_K1", "T_K2"),
    ("T_Plate1", "T_Plate2", "T_Housing", "s_Touch1", "s_Touch2"),
    ("Mu_K1", "Mu_K2", "Wear1", "Wear2"),
    ("Slip_K1", "Slip_K2", "T_Case", "T_EngineTrue"),
    _RAIL_SIGNALS,
)
# each group's bit (Final: compiled as constants, not looked up in the module each step)
EVERY_STEP: Final = 1 << 0
G_SPEEDS: Final = 1 << 1
G_ENGINE: Final = 1 << 2
G_DRIVER: Final = 1 << 3
G_BRAKES: Final = 1 << 4
G_SUPPLY: Final = 1 << 5
G_TRUTH: Final = 1 << 6
G_SLIP_ENERGY: Final = 1 << 7
G_THERMAL: Final = 1 << 8
G_FRICTION: Final = 1 << 9
G_SLIP: Final = 1 << 10
G_RAILS: Final = 1 << 11
ALL_GROUPS: Final = (1 << 12) - 1
#: output name -> its group's bit
OUTPUT_GROUP_OF: dict[str, int] = {name: 1 << i for i, names in enumerate(OUTPUT_GROUPS) for name in names}


def _is_finite(x: float) -> bool:
    """math.isfinite, natively: x - x is 0 for every finite x and NaN for an infinity or a NaN (compiled code calls
    math.isfinite through the module, a boxed Python call)."""
    return x - x == 0.0


def _clamp(x: float, lo: float, hi: float) -> float:
    """min(max(x, lo), hi) by comparisons (min and max are generic calls in compiled code)."""
    return hi if x > hi else (lo if x < lo else x)


def _finite(x: float, fallback: float = 0.0) -> float:
    return x if _is_finite(x) else fallback


class Plant:
    def __init__(
        self,
        params: dict | str = "detailed",
        scenario: Scenario | str | None = "idle",
        faults: tuple[Fault, ...] = (),
    ) -> None:
        prm = load_params(params) if isinstance(params, str) else params
        self.prm = prm
        self.h = float(prm["solver"]["step_s"])
        # declared to the node (hil.runtime.node): it steps the plant every h of simulated time, or refuses a step
        # that is no whole number of its ticks (the plant would otherwise integrate h per tick of another length)
        self.task_period_s = self.h
        self.n_sub = int(prm["solver"]["hydraulic_substeps"])
        oil, ori = prm["oil"], prm["orifice"]
        orifice = Orifice(ori["discharge_coefficient"], oil["density_kg_m3"], ori["p_critical_pa"])
        # the orifice's laminar limit: (its smoothing floor, density, Cd, hydraulic diameter, critical Reynolds)
        self.laminar = (
            float(ori["p_critical_pa"]),
            float(oil["density_kg_m3"]),
            float(ori["discharge_coefficient"]),
            float(ori["hydraulic_diameter_m"]),
            float(ori["critical_reynolds"]),
        )
        self.orifice = orifice
        self.supply = Supply(prm["supply"], oil)
        self.reducers = (
            ReducingValve(prm["reducing_valve"], oil, orifice),
            ReducingValve(prm["reducing_valve"], oil, orifice),
        )
        clutch_cls = HydromechanicalClutch if prm["clutch_model"] == "detailed" else IdealClutch
        self.clutches = (clutch_cls(prm, 1, orifice), clutch_cls(prm, 2, orifice))
        self.actuators = GearActuators(prm["gear_actuator"])
        gb = prm["gearbox"]
        self.ratio = {
            g: r * (gb["final_drive_a"] if g in gb["final_drive_a_gears"] else gb["final_drive_b"])
            for g, r in gb["ratios"].items()
        }
        self.gear_ratio = {g: float(r) for g, r in gb["ratios"].items()}  # i_g, without the final drive
        self.eff = float(gb["efficiency"])
        self.p_nom = float(prm["reducing_valve"]["set_pressure_pa"])
        self.sync_slip = float(gb["sync_slip_rad_s"])
        self.engine = Engine(prm["engine"])
        self.torque_estimate = TorqueEstimate(prm["engine_ecu"], self.h)
        self.t_engine_bus = 0.0  # T_Engine as the ECU reports it
        self.vehicle = Vehicle(prm["vehicle"])
        co = prm["compliance"]
        j_primary = float(co["dmf_primary_inertia_kg_m2"])
        j_engine = float(prm["engine"]["inertia_kg_m2"])  # crank, both flywheel masses and the clutch housing
        j_shaft = float(gb["shaft_inertia_kg_m2"])
        inertias = [j_engine - j_primary, j_shaft, j_shaft, self.vehicle.inertia, float(co["output_inertia_kg_m2"])]
        self.driveline = Driveline([*inertias, j_primary])
        self.k_dmf, self.c_dmf = float(co["dmf_stiffness_nm_per_rad"]), float(co["dmf_damping_nm_s_per_rad"])
        lo = prm["losses"]
        self.open_drag = float(lo["open_clutch_drag_nm"])
        self.loss_c0, self.loss_c1 = float(lo["shaft_drag_nm"]), float(lo["shaft_viscous_nm_s_per_rad"])
        self.loss_w0 = float(lo["shaft_drag_smoothing_rad_s"])
        self.loss_c1_ref = self.loss_c1
        self.churn_exponent = float(lo["churning_viscosity_exponent"])
        # synchroniser rings of the idlers not engaged: an oil film in each cone drags the idler towards its hub
        self.ring_drag_ref = float(lo["sync_ring_drag_nm_s_per_rad"])
        self.ring_drag_exponent = float(lo["sync_ring_drag_viscosity_exponent"])
        self.ring_gears = (
            [(self.ratio[g], float(gb["ratios"][g])) for g in ("1", "3", "5", "7")],
            [(self.ratio[g], float(gb["ratios"][g])) for g in ("2", "4", "6", "R")],
        )
        self.ring_drag = 0.0  # Nm s/rad at the cone, at the oil's present temperature
        # per shaft's four idlers: R (overall ratio) and c / i_g^2 at the present ring drag (_apply_oil_temperature)
        self._ring_r: list[float] = [float(r_total) for gears in self.ring_gears for r_total, _ in gears]
        self._ring_k: list[float] = [0.0] * len(self._ring_r)
        self._ring_n1 = len(self.ring_gears[0])  # shaft 1's idlers first in those lists, then shaft 2's
        self.k_hs, self.c_hs = float(co["halfshaft_stiffness_nm_per_rad"]), float(co["halfshaft_damping_nm_s_per_rad"])
        self.twist_dmf = 0.0  # rad, primary ahead of secondary
        self.twist_hs = 0.0  # rad, output ahead of wheels
        self.t_dmf = 0.0
        self.t_halfshaft = 0.0
        cl = prm["clutch"]
        self.friction = LiningFriction(prm["friction"])
        ratio = self.friction.static_ratio
        self.k_links = [Link(E, S1, static_factor=ratio), Link(E, S2, static_factor=ratio)]
        self.thermal = ClutchThermal(prm["clutch_thermal"], float(prm["environment"]["ambient_degc"]))
        self.touch_point = float(cl["touch_point_m"])
        self.sync_links = [Link(S1, OUT), Link(S2, OUT)]
        self.gear_links = [Link(S1, OUT, rigid=True), Link(S2, OUT, rigid=True)]
        self.ground = Link(W, GROUND)
        self.scenario = load_scenario(scenario) if isinstance(scenario, str) else scenario
        self.driver = Driver(self.scenario) if self.scenario is not None else None
        self.e_slip = [0.0, 0.0]
        self.clamped = 0
        self.nonfinite = 0
        self.ignition = False
        self.hold = False
        self.pedal = 0.0
        self.brake = 0.0
        self.dither_phase = 0.0
        self.a_vehicle = 0.0
        self.t_output = 0.0
        # every output from the start, in OUTPUT_GROUPS' order (a step writes only the groups it is asked for)
        self.outputs: dict[str, float] = dict.fromkeys(OUTPUT_GROUP_OF, 0.0)
        sen = prm["sensors"]
        self.rng = np.random.default_rng(sen["seed"])
        self.noise = (float(sen["noise_pressure_pa"]), float(sen["noise_position_m"]), float(sen["noise_speed_rpm"]))
        self.quant = (float(sen["quant_pressure_pa"]), float(sen["quant_position_m"]), float(sen["quant_speed_rpm"]))
        self.p_offset = float(sen["offset_pressure_pa"])
        self.oil = Oil(prm["oil"], float(prm["environment"]["ambient_degc"]))
        # a transmission at rest has one temperature: the case starts at the oil's
        self.case = GearboxCase(prm["gearbox_thermal"], self.oil.temp, float(prm["environment"]["ambient_degc"]))
        self.p_gearbox = 0.0  # W: mesh, bearing, churning and synchroniser-ring losses of the last step
        self.q_housing = 0.0  # W: from the clutch housing into the case, last step
        self._oil_refs = self._hydraulic_references()
        self._init_faults([*(self.scenario.faults if self.scenario is not None else []), *faults])
        self._apply_oil_temperature()
        self._oil_steps = 0

    # -- faults (plant/faults.py) -------------------------------------------
    def _init_faults(self, faults: list[Fault]) -> None:
        if faults and not isinstance(self.clutches[0], HydromechanicalClutch):
            raise FaultError("faults need the detailed clutch model (clutch_model = 'detailed')")
        self.t = 0.0
        self.pending: list[Fault] = sorted(faults, key=lambda f: f.at_s)
        self.active: list[Fault] = []
        self.fault_mask = 0  # HIL_Health.FaultsActive: bit (FaultKind - 1) per kind active
        self.fault_log: list[tuple[float, str, str]] = []  # (t, "on"/"off", fault) for the report
        self._next_fault_s = self.pending[0].at_s if self.pending else math.inf
        self.leak_factor = [1.0, 1.0]
        self.judder = [0.0, 0.0]
        self._held: dict[tuple[int, int], float] = {}  # a stuck sensor's reading at the onset
        self._q_pump0 = self.supply.q_pump
        self._v_gas0 = self.supply.v_gas
        self._p_set0 = self.reducers[0].p_set

    def inject(self, fault: Fault) -> None:
        """Add a fault (it starts at its at_s, or at once if that has passed); it replaces one of its kind on its
        target (a test bench that repeats its command must not stack faults)."""
        for f in [f for f in self.active if f.kind is fault.kind and f.target == fault.target]:
            self._switch_fault(f, False)
        self.pending = [f for f in self.pending if not (f.kind is fault.kind and f.target == fault.target)]
        self.pending.append(fault)
        self.pending.sort(key=lambda f: f.at_s)
        self._next_fault_s = min(self._next_fault_s, fault.at_s)

    def clear_faults(self, kind: int = 0, target: int = -1) -> int:
        """End the active faults of `kind` (0: all) on `target` (-1: any) now; returns how many ended."""
        ended = [f for f in self.active if kind in (0, int(f.kind)) and target in (-1, f.target)]
        for f in ended:
            self._switch_fault(f, False)
        return len(ended)

    def _update_faults(self, t: float) -> None:
        for f in [f for f in self.active if f.until_s <= t]:
            self._switch_fault(f, False)
        while self.pending and self.pending[0].at_s <= t:
            self._switch_fault(self.pending.pop(0), True)
        ends = [f.until_s for f in self.active]
        self._next_fault_s = min([*ends, self.pending[0].at_s if self.pending else math.inf])

    def _switch_fault(self, f: Fault, on: bool) -> None:
        if on:
            self.active.append(f)
        else:
            self.active.remove(f)
        self.fault_log.append((self.t, "on" if on else "off", str(f)))
        self.fault_mask = 0
        for a in self.active:
            self.fault_mask |= 1 << (int(a.kind) - 1)
        k, i = f.kind, f.target - 1
        if k in _SENSOR_KINDS:
            if on:
                name = {
                    FaultKind.PRESSURE_STUCK: f"p_Cyl{f.target}",
                    FaultKind.POSITION_STUCK: f"s_C{f.target}",
                }.get(k)
                if name is not None:
                    self._held[(int(k), f.target)] = self.outputs.get(name, 0.0)
            return
        c = self.clutches[i] if f.target in (1, 2) else None
        if k is FaultKind.VALVE_STUCK and isinstance(c, HydromechanicalClutch):
            spool = c.valve.spool
            spool.jammed = on
            if on:
                spool.x, spool.v = max(-1.0, min(1.0, f.value)), 0.0
        elif k is FaultKind.VALVE_STICKY and isinstance(c, HydromechanicalClutch):
            factor = f.value if on else 1.0 / f.value
            c.valve.spool.f_static *= factor
            c.valve.spool.f_coulomb *= factor
        elif k is FaultKind.CYLINDER_LEAK:
            self.leak_factor[i] = f.value if on else 1.0
            self._apply_oil_temperature()
        elif k in (FaultKind.PUMP_FAILURE, FaultKind.PUMP_WEAK):
            self.supply.q_pump = self._q_pump0 * ((0.0 if k is FaultKind.PUMP_FAILURE else f.value) if on else 1.0)
        elif k is FaultKind.ACCUMULATOR_GAS_LOSS:
            self.supply.v_gas = self._v_gas0 * (f.value if on else 1.0)
        elif k is FaultKind.REDUCER_STUCK_HIGH:
            self.reducers[i].p_set = 1e9 if on else self._p_set0  # fully open: the line follows the supply
        elif k is FaultKind.REDUCER_DRIFT and not on:
            self.reducers[i].p_set = self._p_set0
        elif k is FaultKind.CLUTCH_JUDDER:
            self.judder[i] = f.value if on else 0.0
        elif k is FaultKind.ACTUATOR_JAM:
            self.actuators.rails[i].jammed = on
        elif k is FaultKind.SYNC_FAILURE:
            self.actuators.rails[i].sync_failed = on

    def _drift_faults(self, t: float) -> None:
        """The faults whose effect grows with time since their onset (reducing valve drift)."""
        for f in self.active:
            if f.kind is FaultKind.REDUCER_DRIFT:
                red = self.reducers[f.target - 1]
                red.p_set = max(0.0, self._p_set0 + f.value * 1e5 * (t - f.at_s))

    def _sensor_faults(self, out: dict[str, float], groups: int) -> None:
        t = self.t
        for f in self.active:
            k = f.kind
            if k is FaultKind.SPEED_DROPOUT:
                if groups & G_SPEEDS:
                    out[_SPEED_SIGNALS[f.target - 1]] = 0.0
            elif k is FaultKind.POSITION_LOST:
                out[f"s_C{f.target}"] = 0.0
            elif k is FaultKind.POSITION_STUCK:
                out[f"s_C{f.target}"] = self._held.get((int(k), f.target), 0.0)
            elif k in _SENSOR_KINDS:
                name = f"p_Cyl{f.target}"
                if k is FaultKind.PRESSURE_OFFSET:
                    out[name] += f.value
                elif k is FaultKind.PRESSURE_DRIFT:
                    out[name] += f.value * (t - f.at_s)
                elif k is FaultKind.PRESSURE_STUCK:
                    out[name] = self._held.get((int(k), f.target), 0.0)
                elif k is FaultKind.PRESSURE_NOISE:
                    out[name] += float(self.rng.normal(0.0, f.value))
                else:
                    out[name] = P_CYL_FULL_SCALE_BAR

    # -- oil temperature ----------------------------------------------------
    def _hydraulic_references(self) -> dict[str, float]:
        """The parameters that depend on the oil's temperature, as given (at oil.reference_degc)."""
        ref = {
            "supply_leak": self.supply.c_leak,
            "supply_beta": self.supply.beta,
            "red_leak": self.reducers[0].c_leak,
            "red_tau": self.reducers[0].tau,
            "red_beta": self.reducers[0].beta,
        }
        c = self.clutches[0]
        if isinstance(c, HydromechanicalClutch):
            ref.update(cyl_leak=c.c_leak, cyl_beta=c.beta, seal_c_v=c.c_v, spool_zeta=c.valve.spool.zeta)
        return ref

    def _apply_oil_temperature(self) -> None:
        """Viscosity and bulk modulus at the oil's temperature into the components (plant/oil.py gives the laws)."""
        ref = self._oil_refs
        r = self.oil.viscosity_ratio()
        damping = r**self.oil.damping_exponent
        beta = self.oil.bulk_modulus_factor()
        p_smooth, rho, cd, d_h, re_cr = self.laminar
        nu = self.oil.viscosity_m2_s()
        # laminar below the critical Reynolds number of the jet; never below the smoothing value
        p_cr = max(p_smooth, laminar_transition_pa(nu, rho, cd, d_h, re_cr))
        # churning and the synchroniser rings' film run in the gearbox's oil, at the case's temperature
        r_case = viscosity(self.case.temp, self.oil.a, self.oil.b) / self.oil.nu_ref
        self.ring_drag = self.ring_drag_ref * r_case**self.ring_drag_exponent
        c = self.ring_drag
        self._ring_k = [c / (r_gear * r_gear) for gears in self.ring_gears for _, r_gear in gears]
        self.loss_c1 = self.loss_c1_ref * r_case**self.churn_exponent
        self.orifice.p_cr2 = p_cr * p_cr
        self.supply.c_leak = ref["supply_leak"] / r
        self.supply.beta = ref["supply_beta"] * beta
        for red in self.reducers:
            red.c_leak, red.tau, red.beta = ref["red_leak"] / r, ref["red_tau"] * damping, ref["red_beta"] * beta
        for n, c in enumerate(self.clutches):
            if isinstance(c, HydromechanicalClutch):
                v = c.valve
                v.r_line = passage_resistance(v.length, v.diameter, rho, nu) if v.length > 0.0 else 0.0
                c.c_leak = ref["cyl_leak"] / r * self.leak_factor[n]
                c.beta, c.c_v = ref["cyl_beta"] * beta, ref["seal_c_v"] * damping
                c.valve.spool.zeta = ref["spool_zeta"] * damping

    # -- helpers ------------------------------------------------------------
    def _command(self, inputs: dict[str, float], name: str, fallback: float) -> float:
        v = inputs.get(name, fallback)
        if not _is_finite(v):
            self.nonfinite += 1
            return fallback
        if v > 1.0 or v < -1.0:
            self.clamped += 1
            return 1.0 if v > 1.0 else -1.0
        return v

    def shaft_speed_target(self, gear: str, w_wheel: float) -> float:
        return self.ratio[gear] * w_wheel

    # -- one tick -----------------------------------------------------------
    def step(
        self, t: float, inputs: Mapping[str, float], stale: frozenset[str] = frozenset(), groups: int = ALL_GROUPS
    ) -> dict[str, float]:
        """Advance by one step to time t (s) and return the outputs, the groups in `groups` (OUTPUT_GROUPS' bits)
        written at t; `stale` names the received messages currently timed out."""
        # a dict from here on: compiled code reads a dict natively, any other Mapping through a Python method call
        inp: dict[str, float] = inputs if isinstance(inputs, dict) else dict(inputs)
        h = self.h
        self.t = t
        if t >= self._next_fault_s:
            self._update_faults(t)
        if self.active:
            self._drift_faults(t)
        self.reducers[0].vented = inp.get("SafetyValve1", 0.0) >= 0.5
        self.reducers[1].vented = inp.get("SafetyValve2", 0.0) >= 0.5
        s_ccv = (self._command(inp, "S_CCV1", -1.0), self._command(inp, "S_CCV2", -1.0))
        s_ga = [self._command(inp, name, 0.0) for name in _GA_INPUTS]
        amp = _clamp(_finite(inp.get("DitherAmp", 0.0)), 0.0, 0.2)
        freq = _clamp(_finite(inp.get("DitherFreq", 0.0)), 0.0, 500.0)
        iv_active = inp.get("TrqIntervReq", 0.0) >= 0.5
        iv_limit = _finite(inp.get("TrqLimitReq", 1000.0), 1000.0)
        self.hold = inp.get("HoldReq", 0.0) >= 0.5
        if self.driver is not None:
            v_kmh = self.driveline.w[W] * self.vehicle.r * 3.6
            self.ignition, self.pedal, self.brake = self.driver.pedals(t, h, v_kmh)
        self._update_linings()
        self._hydraulics(t, h, s_ccv, s_ga, amp, freq)
        self._couple_links()
        self._mechanics(t, h, iv_active, iv_limit)
        sup = self.supply
        q_pump = sup.q_pump * max(0.0, 1.0 - sup.loss * sup.p) if sup.pump_on else 0.0
        q_oil = self.oil.step(h, sup.p * q_pump, self.case.temp)
        self.case.step(h, self.p_gearbox, self.q_housing + q_oil, self.driveline.w[W] * self.vehicle.r)
        self._oil_steps += 1
        if self._oil_steps % 10 == 0:  # the oil's temperature changes over seconds: every 10 ms is exact enough
            self._apply_oil_temperature()
        return self._outputs(groups)

    def _update_linings(self) -> None:
        """Friction over slip and temperature, and the touch point over temperature and wear, for this step."""
        w = self.driveline.w
        for i, shaft in enumerate((S1, S2)):
            c = self.clutches[i]
            slip = w[E] - w[shaft]
            c.mu = self.friction.kinetic(slip, self.thermal.plate[i])
            if self.judder[i] != 0.0:  # a judder fault: this clutch's friction falls with slip below the band
                band = self.friction.judder_band
                c.mu = max(c.mu + self.judder[i] * (min(abs(slip), band) - band), 0.01)
            c.spring.s_tp = self.touch_point + self.thermal.touch_point_shift(i)

    def _hydraulics(
        self, t: float, h: float, s_ccv: tuple[float, float], s_ga: list[float], amp: float, freq: float
    ) -> None:
        """Gear actuators, then the clutch valves, reducing valves and supply, sub-stepped."""
        # gear actuators: slow (tens of ms per stroke), one step per tick; their flow is drawn during the tick
        red0, red1 = self.reducers
        q_ga = self.actuators.step(
            h,
            s_ga,
            (red0.p, red1.p),
            self.p_nom,
            (self._synchronised(1), self._synchronised(2)),
            (self.k_links[0].torque, self.k_links[1].torque),
        )
        # hydraulics: sub-stepped, implicit pressure nodes
        hs = h / self.n_sub
        c1, c2 = self.clutches
        dith = amp > 0.0 and freq > 0.0
        w_d = 2.0 * math.pi * freq
        for j in range(self.n_sub):
            dither = amp * math.sin(w_d * (t + j * hs)) if dith else 0.0
            u1, u2 = s_ccv[0] + dither, s_ccv[1] + dither
            c1.step(hs, 1.0 if u1 > 1.0 else (-1.0 if u1 < -1.0 else u1), red0.p)
            c2.step(hs, 1.0 if u2 > 1.0 else (-1.0 if u2 < -1.0 else u2), red1.p)
            # each half's reducing valve, then the supply with what both draw (the pairs by name: a tuple indexed
            # by a variable is built as a Python tuple each time in compiled code)
            p_sup = self.supply.p
            red0.step(hs, p_sup, c1.q_in + q_ga[0], c1.dq_in_dpred)
            red1.step(hs, p_sup, c2.q_in + q_ga[1], c2.dq_in_dpred)
            self.supply.step(hs, 0.0 + red0.q_in + red1.q_in, 0.0 + red0.dq_in_dps + red1.dq_in_dps)

    def _couple_links(self) -> None:
        """The driveline links of this step: clutch capacities, engaged gears (rigid), synchronisers."""
        dl = self.driveline
        for i, k in enumerate((1, 2)):
            # an open dry clutch still drags (lining contact, air): it spins a free shaft up towards the engine
            self.k_links[i].capacity = max(self.clutches[i].capacity, self.open_drag)
            gear = self.actuators.engaged(k)
            gl = self.gear_links[i]
            was = gl.rigid
            gl.rigid = gear is not None
            if gear is not None:
                gl.ratio = self.ratio[gear]
                if not was:
                    dl._project([*self.k_links, *self.gear_links, self.ground])
            sync_gear, t_sync = self.actuators.syncing(k)
            sl = self.sync_links[i]
            if sync_gear is not None and gear is None:
                if sl.ratio != self.ratio[sync_gear]:
                    sl.stuck = False
                # the cone slips between the idler (shaft speed / i_g) and its hub: referred to the input shaft,
                # where the link acts, its torque is divided by the gear's own ratio i_g
                sl.ratio, sl.capacity = self.ratio[sync_gear], t_sync / abs(self.gear_ratio[sync_gear])
            else:
                sl.capacity, sl.stuck = 0.0, False

    def _mechanics(self, t: float, h: float, iv_active: bool, iv_limit: float) -> None:
        """Engine, vehicle loads and the driveline step; output torque, acceleration and slip energy."""
        dl = self.driveline
        w = dl.w
        grade = self.scenario.grade_pct(t) if self.scenario else 0.0
        brake = self.brake
        if self.hold and abs(w[W] * self.vehicle.r * 3.6) < self.vehicle.hold_max_kmh:
            brake = max(brake, self.vehicle.hold_brake)  # the ESC holds the car at standstill (HoldReq)
        self.ground.capacity = self.vehicle.friction_capacity(brake)
        t_eng = self.engine.step(h, w[P], self.ignition, self.pedal, iv_active, iv_limit)
        self.t_engine_bus = self.torque_estimate.step(t_eng, self.engine.running)
        veh = self.vehicle
        t_wheel = -veh.drag_torque(w[W]) - veh.rolling_torque(w[W], grade) - veh.grade_torque(grade)
        # dual-mass flywheel and half-shafts: spring-dampers, explicit (symplectic: the twist below uses the new
        # speeds); both modes resolve with >= 30 steps per period at 1 ms
        self.t_dmf = self.k_dmf * self.twist_dmf + self.c_dmf * (w[P] - w[E])
        self.t_halfshaft = self.k_hs * self.twist_hs + self.c_hs * (w[OUT] - w[W])
        p_mesh = 0.0
        if self.eff < 1.0 and w[W] != 0.0:
            # lossy gear pair: mesh loss (1 - eta) of the torque each engaged gear carried in the last step,
            # as a drag at the wheels (keeps the rigid constraints exact)
            carried = 0.0
            for gl in self.gear_links:
                if gl.rigid:
                    carried += abs(gl.torque * gl.ratio)
            t_wheel -= math.copysign((1.0 - self.eff) * carried, w[W])
            p_mesh = (1.0 - self.eff) * carried * abs(w[W])
        links = [*self.k_links, *self.sync_links, *self.gear_links, self.ground]
        w_old_wheel = w[W]
        ring1, out1 = self.ring_drag_torques(0, w[S1], w[OUT])
        ring2, out2 = self.ring_drag_torques(1, w[S2], w[OUT])
        loss1, loss2 = self._shaft_loss(w[S1]), self._shaft_loss(w[S2])
        # the gearbox's losses as heat (W): what the drags take from the shafts and the output
        self.p_gearbox = (
            p_mesh - loss1 * w[S1] - loss2 * w[S2] - (ring1 * w[S1] + ring2 * w[S2] + (out1 + out2) * w[OUT])
        )
        tau = [
            self.t_dmf,
            loss1 + ring1,
            loss2 + ring2,
            t_wheel + self.t_halfshaft,
            out1 + out2 - self.t_halfshaft,
            t_eng - self.t_dmf,
        ]
        dl.step(h, tau, links)
        w = dl.w
        self.twist_dmf += h * (w[P] - w[E])
        self.twist_hs += h * (w[OUT] - w[W])
        self.a_vehicle = (w[W] - w_old_wheel) / h * self.vehicle.r
        self.t_output = self.t_halfshaft  # what a torque sensor on the half-shafts reads
        power = [0.0, 0.0]
        for i, k in enumerate((S1, S2)):
            if not self.k_links[i].stuck:
                power[i] = abs(self.k_links[i].torque * (w[E] - w[k]))
            self.e_slip[i] = self.e_slip[i] + power[i] * h
        self.q_housing = self.thermal.step(h, (power[0], power[1]), w[E], self.case.temp)

    def _shaft_loss(self, w_shaft: float) -> float:
        """Bearing and churning losses of an input shaft with its idler gears (Nm, against its rotation)."""
        return -(self.loss_c0 * math.tanh(w_shaft / self.loss_w0) + self.loss_c1 * w_shaft)

    def ring_drag_torques(self, i: int, w_shaft: float, w_out: float) -> tuple[float, float]:
        """Drag of input shaft i's synchroniser rings: (torque on the shaft, torque on the output) in Nm.

        Gear g (overall ratio R = i_g * i_final) has its idler meshed with the shaft and its hub on the output
        shaft: the cone slips at (w_shaft - R w_out) / i_g, and its film drags with c * slip. Referred to the
        input shaft that is -c / i_g^2 * (w_shaft - R w_out), and the output gets R times the opposite; the sum
        of both powers is the loss c * slip^2. An engaged gear's ring has no slip, so it drops out by itself.
        """
        t_shaft = 0.0
        t_out = 0.0
        ks, rs = self._ring_k, self._ring_r
        lo, hi = (0, self._ring_n1) if i == 0 else (self._ring_n1, len(rs))
        for j in range(lo, hi):
            r_total = rs[j]
            t = ks[j] * (w_shaft - r_total * w_out)  # ks[j] = c / i_g^2
            t_shaft -= t
            t_out += r_total * t
        return t_shaft, t_out

    def _synchronised(self, shaft: int) -> bool:
        sl = self.sync_links[shaft - 1]
        if sl.capacity <= 0.0:
            return False
        return sl.stuck or abs(sl.slip(self.driveline.w)) < self.sync_slip

    def write_outputs(self, groups: int = ALL_GROUPS) -> dict[str, float]:
        """The outputs with `groups` written from the state now (the end of the last step): every one by default."""
        return self._outputs(groups)

    def _sensor(self, x: float, sd: float, q: float) -> float:
        """Measured value: Gaussian noise of standard deviation sd, then quantisation to steps of q (0: off)."""
        if sd > 0.0:
            x += float(self.rng.normal(0.0, sd))
        return round(x / q) * q if q > 0.0 else x

    def _outputs(self, groups: int = ALL_GROUPS) -> dict[str, float]:
        """Write the output groups in `groups` (bits of OUTPUT_GROUPS; the clutch sensors every step) into
        self.outputs, the same dict each step; the others keep the values of their last step."""
        w = self.driveline.w
        noise_p, noise_s, noise_n = self.noise
        q_p, q_s, q_n = self.quant
        sensor = self._sensor
        c1, c2 = self.clutches
        eng = self.engine
        out = self.outputs
        groups |= EVERY_STEP
        # in OUTPUT_GROUPS' order: with every group, the sensor noise is drawn in the order of the names
        out["p_Cyl1"] = sensor(c1.p + self.p_offset, noise_p, q_p) / 1e5
        out["p_Cyl2"] = sensor(c2.p + self.p_offset, noise_p, q_p) / 1e5
        out["s_C1"] = sensor(c1.plate_position, noise_s, q_s)
        out["s_C2"] = sensor(c2.plate_position, noise_s, q_s)
        if groups & G_SPEEDS:
            out["n_Shaft1"] = sensor(w[S1] * RPM_PER_RAD_S, noise_n, q_n)
            out["n_Shaft2"] = sensor(w[S2] * RPM_PER_RAD_S, noise_n, q_n)
            out["n_Output"] = w[W] * RPM_PER_RAD_S
        if groups & G_ENGINE:
            out["EngineRunning"] = float(eng.running)
            out["TrqIntervActive"] = float(eng.intervention_active)
            out["n_Engine"] = sensor(w[P] * RPM_PER_RAD_S, noise_n, q_n)  # the crank sensor, on the primary
            out["T_Engine"] = self.t_engine_bus  # the ECU's estimate (plant/engine_ecu.py)
            out["T_EngineDemand"] = eng.t_demand
        if groups & G_DRIVER:
            out["Ignition"] = float(self.ignition)
            out["AccelPedal"] = self.pedal * 100.0
            out["Throttle"] = eng.throttle * 100.0
        if groups & G_BRAKES:
            out["BrakeActive"] = float(self.brake > 0.02)
            out["BrakePedal"] = self.brake * 100.0
            out["v_Vehicle"] = w[W] * self.vehicle.r * 3.6
        if groups & G_SUPPLY:
            out["PumpOn"] = float(self.supply.pump_on)
            out["p_Supply"] = self.supply.p / 1e5
            out["p_Red1"] = self.reducers[0].p / 1e5
            out["p_Red2"] = self.reducers[1].p / 1e5
            out["T_Oil"] = self.oil.temp
        if groups & G_TRUTH:
            out["T_C1_Cap"] = c1.capacity
            out["T_C2_Cap"] = c2.capacity
            out["T_Output"] = self.t_output
            out["a_Vehicle"] = self.a_vehicle
            out["GearEngaged1"] = GEAR_CODE[self.actuators.engaged(1)]
            out["GearEngaged2"] = GEAR_CODE[self.actuators.engaged(2)]
        if groups & G_SLIP_ENERGY:
            out["E_Slip1"] = self.e_slip[0] % E_SLIP_WRAP
            out["E_Slip2"] = self.e_slip[1] % E_SLIP_WRAP
            out["T_K1"] = self.k_links[0].torque
            out["T_K2"] = self.k_links[1].torque
        if groups & G_THERMAL:
            out["T_Plate1"] = self.thermal.plate[0]
            out["T_Plate2"] = self.thermal.plate[1]
            out["T_Housing"] = self.thermal.housing
            out["s_Touch1"] = c1.spring.s_tp
            out["s_Touch2"] = c2.spring.s_tp
        if groups & G_FRICTION:
            out["Mu_K1"] = c1.mu
            out["Mu_K2"] = c2.mu
            out["Wear1"] = self.thermal.wear[0]
            out["Wear2"] = self.thermal.wear[1]
        if groups & G_SLIP:
            out["Slip_K1"] = (w[E] - w[S1]) * RPM_PER_RAD_S
            out["Slip_K2"] = (w[E] - w[S2]) * RPM_PER_RAD_S
            out["T_Case"] = self.case.temp
            out["T_EngineTrue"] = eng.t_net
        if groups & G_RAILS:
            for name, rail in zip(_RAIL_SIGNALS, self.actuators.rails):
                out[name] = rail.x * 1000.0
        if self.active:
            self._sensor_faults(out, groups)
        total = 0.0
        for i, names in enumerate(OUTPUT_GROUPS):
            if groups & (1 << i):
                for name in names:
                    total += out[name]
        if not _is_finite(total):  # a NaN or an infinity anywhere makes the sum one: only then look for it
            for i, names in enumerate(OUTPUT_GROUPS):
                if groups & (1 << i):
                    for name in names:
                        if not _is_finite(out[name]):
                            self.nonfinite += 1
                            out[name] = 0.0
        return out
