"""The schema of the TCU stub's calibration (tcu_stub/params.toml): unit, range, source tag and source of every key.

As plant/param_schema.py is for the plant, but the ECU's own: the TCU may not import the plant, and its figures are
what a calibration engineer would write, not the plant's truth. Ranges are sanity bounds (a typo or a wrong unit is
caught: bar for Pa, mm for m). Tags: Q = stated by a source, C = computed, E = estimate or tuned (reason given),
S = a setting. `hil tcu-cal` prints this table with the values of a calibration file.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class CalParam:
    unit: str
    lo: float | None  # inclusive; None: no bound (a flag)
    hi: float | None
    tag: str  # Q, C, E or S (above)
    source: str
    kind: str = "number"  # number, numbers (a list), bool, ratios (gear -> ratio), rails (gear -> [rail, direction])

    def range_text(self) -> str:
        return "" if self.lo is None else f"{self.lo:g} .. {self.hi:g} {self.unit}".rstrip(" -")


SCHEMA: dict[str, CalParam] = {
    "task.period_s": CalParam("s", 0.0005, 0.02, "S", "the DBC's cycle of TCU_ClutchCmd and MECH_Clutch (2 ms)"),
    "clutch_characteristic.position_m": CalParam(
        "m", 0, 0.01, "E", "from the plant's nominal data (capacity over plate position)", "numbers"
    ),
    "clutch_characteristic.capacity_nm": CalParam(
        "Nm", 0, 3000, "E", "from the plant's nominal data (capacity over plate position)", "numbers"
    ),
    "clutch_characteristic.touch_point_m": CalParam(
        "m", 0, 0.01, "E", "from the plant's nominal data (capacity over plate position)"
    ),
    "clutch_characteristic.touch_pressure_bar": CalParam(
        "bar", 0, 60, "E", "disc-spring force at the touch point over the piston area, plus seal friction"
    ),
    "inner_loop.kp_per_bar": CalParam(
        "1/bar", 0, 1, "E", "ACTIVE: the linearised loop (`hil tune`) is unstable above ~0.1/bar"
    ),
    "inner_loop.ki_per_bar_s": CalParam(
        "1/(bar s)", 0, 100, "E", "empirically tuned, as in the seed paper (`hil tune`)"
    ),
    "inner_loop.fill_kp_per_bar": CalParam(
        "1/bar", 0, 2, "E", "PREFILL and EMPTYING: the piston moves, the volume is soft, full flow wanted"
    ),
    "inner_loop.oil_temperature_degc": CalParam("degC", -40, 150, "E", "tuned on cold bench runs", "numbers"),
    "inner_loop.active_gain_factor": CalParam(
        "-", 0.2, 5.0, "E", "ACTIVE gain over T_Oil: the cold valve is slower and its loop gain lower", "numbers"
    ),
    "outer_loop.kp_bar_per_m": CalParam(
        "bar/m", 0, 1000000.0, "C", "T-sigma method on the linearised loop (`hil tune`)"
    ),
    "outer_loop.ti_s": CalParam("s", 0, 10, "C", "T-sigma method on the linearised loop (`hil tune`)"),
    "outer_loop.max_pressure_bar": CalParam(
        "bar", 0, 60, "E", "set point limit: above the reducing valve's 16 bar, so saturation shows as a full command"
    ),
    "prefill.fill_pressure_bar": CalParam(
        "bar", 0, 60, "E", "fast-fill set point; the piston moves at full valve flow"
    ),
    "prefill.fast_fill_margin_m": CalParam(
        "m", 0, 0.01, "E", "fast fill ends this far before the touch point, then fill-hold"
    ),
    "prefill.hold_pressure_margin_bar": CalParam(
        "bar", 0, 60, "E", "fill-hold set point above the touch pressure: slow final approach"
    ),
    "prefill.rest_speed_m_per_s": CalParam(
        "m/s", 0, 0.1, "E", "the fill ends when the plate rests (slower than this) at the hold pressure ..."
    ),
    "prefill.rest_time_s": CalParam("s", 0, 10, "E", "... for this long: it rests on the lining, at the kiss point"),
    "prefill.rest_pressure_tolerance_bar": CalParam("bar", 0, 60, "E", "tuned on bench runs"),
    "prefill.timeout_s": CalParam("s", 0, 10, "E", "tuned on bench runs"),
    "prefill.oil_temperature_degc": CalParam("degC", -40, 150, "E", "tuned on bench runs", "numbers"),
    "prefill.fill_pressure_factor": CalParam(
        "-", 0.5, 4.0, "E", "from cold fills of this unit on the bench", "numbers"
    ),
    "prefill.timeout_factor": CalParam("-", 0.5, 5.0, "E", "tuned on bench runs", "numbers"),
    "emptying.done_pressure_bar": CalParam("bar", 0, 60, "E", "tuned on bench runs"),
    "emptying.timeout_s": CalParam("s", 0, 10, "E", "tuned on bench runs"),
    "dither.amplitude": CalParam("-", 0, 1, "Q", "3-10 % of full scale"),
    "dither.frequency_hz": CalParam("Hz", 1, 1000, "Q", "50-200 Hz"),
    "shift.torque_phase_s": CalParam("s", 0, 10, "E", "torque hand-over ramp"),
    "shift.handover_lead": CalParam(
        "-", 1.0, 2.0, "E", "on-coming target at the end of the ramp, times the torque before the shift"
    ),
    "shift.handover_fraction": CalParam(
        "-", 0, 1, "E", "release the off-going clutch once the on-coming one carries this much"
    ),
    "shift.handover_wait_s": CalParam("s", 0, 10, "E", "... or this long after the ramp at the latest"),
    "shift.inertia_target_s": CalParam("s", 0, 10, "E", "desired engine speed synchronisation time"),
    "shift.sync_rpm": CalParam(
        "rpm",
        0,
        8000,
        "E",
        "|slip| below which the on-coming clutch is taken as synchronised (was 40: FINISH with 30-35 rpm left)",
    ),
    "shift.sync_window_s": CalParam(
        "s",
        0,
        10,
        "E",
        "the crank rings on the dual-mass flywheel (8-17 Hz by gear): average the slip over whole periods ...",
    ),
    "shift.sync_hold_s": CalParam("s", 0, 10, "E", "... and hold it within sync_rpm this long before FINISH"),
    "shift.intervention_fraction": CalParam(
        "-", 0, 1, "E", "engine torque limit during the inertia phase, fraction of the torque before it"
    ),
    "shift.landing_fraction": CalParam(
        "-", 0, 1, "E", "below this fraction of the initial slip the torque limit ramps back (soft landing)"
    ),
    "shift.landing_reserve": CalParam(
        "-",
        0,
        1,
        "E",
        "... while the on-coming clutch ramps to this much above it (its capacity error: 6->7 re-slipped at mu 0.25)",
    ),
    "shift.inertia_integral_nm_per_rpm_s": CalParam(
        "Nm/(rpm s)", 0, 10, "E", "up-shift inertia phase: + this x integral of the slip (a weak clutch gets more)"
    ),
    "shift.min_gear_time_s": CalParam("s", 0, 10, "E", "tuned on bench runs"),
    "shift.closed_margin": CalParam("-", 1.0, 3.0, "E", "locked clutch: capacity = margin * engine torque + offset"),
    "shift.closed_offset_nm": CalParam("Nm", 0, 1000, "E", "tuned on bench runs"),
    "shift.up_rpm_base": CalParam("rpm", 500, 8000, "E", "up-shift when the engine would exceed base + slope * pedal"),
    "shift.up_rpm_slope": CalParam("rpm", 0, 8000, "E", "tuned on bench runs"),
    "shift.down_rpm_base": CalParam(
        "rpm", 500, 8000, "E", "down-shift when the engine falls below base + slope * pedal"
    ),
    "shift.down_rpm_slope": CalParam("rpm", 0, 8000, "E", "tuned on bench runs"),
    "shift.up_margin_rpm": CalParam(
        "rpm", 0, 8000, "E", "up-shift only if the next gear stays this far above its own down-shift line"
    ),
    "shift.lug_down_below_rpm": CalParam(
        "rpm", 0, 8000, "E", "in 2nd or above, down-shift at once when the engine falls below this (lugging)"
    ),
    "shift.power_on_above_nm": CalParam(
        "Nm", 0, 1000, "E", "engine torque before the shift above which it is a power-on shift"
    ),
    "shift.min_reference_torque_nm": CalParam(
        "Nm", 0, 1000, "E", "hand-over torque at least this (a shift at near-zero torque still closes)"
    ),
    "shift.flare_hold_fraction": CalParam(
        "-", 0, 1, "E", "power-on down-shift: off-going capacity while the engine flares up"
    ),
    "shift.finish_hold_s": CalParam(
        "s", 0, 10, "E", "FINISH is held at least two TCU_Status cycles (10 ms) so that every trace shows it"
    ),
    "shift.preselect_hold_s": CalParam(
        "s", 0, 10, "E", "the idle shaft's preselection is kept at least this long (no rail swinging with the pedal)"
    ),
    "launch.creep_torque_nm": CalParam("Nm", 0, 1000, "E", "tuned on bench runs"),
    "launch.target_rpm_base": CalParam(
        "rpm", 500, 4000, "E", "engine speed held by the slipping clutch during a launch"
    ),
    "launch.target_rpm_slope": CalParam("rpm", 0, 4000, "E", "tuned on bench runs"),
    "launch.speed_gain_nm_per_rpm": CalParam("Nm/rpm", 0, 5, "E", "tuned on bench runs"),
    "launch.lock_rpm": CalParam("rpm", 0, 8000, "E", "tuned on bench runs"),
    "launch.open_below_kmh": CalParam("km/h", 0, 50, "E", "stop: open the clutch at standstill with the brake on"),
    "launch.rollback_kmh": CalParam(
        "km/h", 0, 50, "E", "a launch rolling backwards faster than this: ESC hold (HoldReq), latched ..."
    ),
    "launch.hold_release_nm": CalParam(
        "Nm", 0, 1000, "E", "the nominal car on a 30 % grade: 82 Nm at the clutch in 1st, +10 %"
    ),
    "launch.relaunch_below_rpm": CalParam(
        "rpm", 0, 8000, "E", "in 1st, slip the clutch again (a new launch) when the engine falls below this"
    ),
    "launch.lock_min_rpm": CalParam("rpm", 0, 8000, "E", "a launch locks up only with the engine above this"),
    "launch.resume_min_rpm": CalParam(
        "rpm", 0, 8000, "E", "after a fault, re-engage a gear at speed only if the engine runs above this in it"
    ),
    "gear_actuator.gain_per_mm": CalParam(
        "1/mm", 0, 10, "E", "tuned against the rails' travel and the x_GA frame's 20 ms cycle"
    ),
    "gear_actuator.engaged_mm": CalParam(
        "mm", 0, 20, "E", "tuned against the rails' travel and the x_GA frame's 20 ms cycle"
    ),
    "gear_actuator.hold_band_mm": CalParam(
        "mm", 0, 20, "E", "tuned against the rails' travel and the x_GA frame's 20 ms cycle"
    ),
    "gear_actuator.engaged_threshold_mm": CalParam(
        "mm", 0, 20, "E", "tuned against the rails' travel and the x_GA frame's 20 ms cycle"
    ),
    "gear_actuator.neutral_mm": CalParam(
        "mm", 0, 20, "E", "interlock: the other rail of a shaft counts as neutral within this"
    ),
    "gear_actuator.neutral_fast_command": CalParam(
        "-", 0, 1, "E", "tuned against the rails' travel and the x_GA frame's 20 ms cycle"
    ),
    "gear_actuator.neutral_slow_from_mm": CalParam(
        "mm", 0, 20, "E", "tuned against the rails' travel and the x_GA frame's 20 ms cycle"
    ),
    "gear_actuator.neutral_slow_command": CalParam(
        "-", 0, 1, "E", "tuned against the rails' travel and the x_GA frame's 20 ms cycle"
    ),
    "gear_actuator.neutral_stop_mm": CalParam(
        "mm", 0, 20, "E", "tuned against the rails' travel and the x_GA frame's 20 ms cycle"
    ),
    "driver.pedal_on": CalParam("-", 0, 1, "E", "accelerator pressed"),
    "driver.brake_on": CalParam("-", 0, 1, "E", "brake pressed"),
    "gearbox.ratios": CalParam(
        "-", -30, 30, "Q", "../shared/reference/parameters.md: gear ratios x final drive", "ratios"
    ),
    "engine.inertia_kg_m2": CalParam(
        "kg m^2", 0.05, 1.0, "E", "a 1.4-2.0 l engine with dual-mass flywheel, primary side"
    ),
    "faults.rx_timeout_recover_s": CalParam("s", 0, 10, "E", "frames must be fresh this long before a fault clears"),
    "adaptation.enabled": CalParam("-", None, None, "E", "tuned on bench runs", "bool"),
    "adaptation.kiss_rest_offset_m": CalParam(
        "m", 0, 0.01, "E", "the cushion's compression at the hold pressure, nominal unit (bench)"
    ),
    "adaptation.kiss_gain": CalParam("-", 0, 1, "E", "part of the measured error taken per engagement"),
    "adaptation.kiss_limit_m": CalParam("m", 0, 0.01, "E", "learnt offset at most +-1 mm"),
    "adaptation.friction_min_slip_rpm": CalParam("rpm", 0, 8000, "E", "friction: only during controlled slip ..."),
    "adaptation.friction_min_torque_nm": CalParam("Nm", 0, 1000, "E", "... at a capacity the torque balance resolves"),
    "adaptation.friction_time_constant_s": CalParam("s", 0, 10, "E", "low-pass of the measured ratio while slipping"),
    "adaptation.friction_max_engine_accel_rad_s2": CalParam(
        "rad/s^2", 0, 1000, "E", "and only with the engine speed nearly steady (J_e alpha < 6 Nm)"
    ),
    "adaptation.friction_other_open_nm": CalParam(
        "Nm", 0, 1000, "E", "... and the other clutch carrying less than this (by its own characteristic)"
    ),
    "adaptation.inertia_friction_gain": CalParam(
        "-", 0, 1, "E", "up-shift inertia phase (impulse balance over the phase): part of the error taken"
    ),
    "adaptation.inertia_friction_min_s": CalParam("s", 0, 10, "E", "... from phases at least this long"),
    "adaptation.friction_factor_min": CalParam("-", 0.1, 3.0, "E", "tuned on bench runs"),
    "adaptation.friction_factor_max": CalParam("-", 0.1, 3.0, "E", "tuned on bench runs"),
    "thermal_protection.enabled": CalParam("-", None, None, "E", "tuned on bench runs", "bool"),
    "thermal_protection.heat_capacity_j_per_k": CalParam(
        "J/K", 100, 10000, "E", "deliberately less than a real plate (~1750 J/K): the estimate runs hot"
    ),
    "thermal_protection.cooling_w_per_k": CalParam(
        "W/K", 0.1, 100, "E", "to the oil temperature it receives (less than the plate really loses)"
    ),
    "thermal_protection.start_degc": CalParam("degC", -40, 400, "E", "unknown at power-up: assume warm"),
    "thermal_protection.hot_degc": CalParam(
        "degC", -40, 400, "E", "CLUTCH_HOT (a warning): launches at the base engine speed whatever the pedal"
    ),
    "thermal_protection.overheat_degc": CalParam(
        "degC", -40, 400, "E", "CLUTCH_OVERHEAT: the launch clutch opens until the estimate is below cooled_degc"
    ),
    "thermal_protection.cooled_degc": CalParam("degC", -40, 400, "E", "back to normal below this"),
    "diagnosis.enabled": CalParam(
        "-", None, None, "E", "false: no monitors (to show what the safety criteria catch without them)", "bool"
    ),
    "diagnosis.period_s": CalParam(
        "s", 0, 10, "E", "the monitors' task (production diagnosis runs in a 10 ms task; the debounces are >= 0.1 s)"
    ),
    "diagnosis.uncommanded_s": CalParam(
        "s",
        0,
        10,
        "E",
        "a clutch told to stay open that engages (past its touch point, with pressure) this long",
    ),
    "diagnosis.engaged_margin_m": CalParam("m", 0, 0.01, "E", "... past the touch point by this"),
    "diagnosis.no_pressure_s": CalParam(
        "s", 0, 10, "E", "an active clutch this far below its pressure set point this long (reduced line there)"
    ),
    "diagnosis.pressure_error_bar": CalParam("bar", 0, 60, "E", "tuned on bench runs"),
    "diagnosis.over_pressure_s": CalParam(
        "s", 0, 10, "E", "an active clutch this far above its set point this long: its valve does not meter"
    ),
    "diagnosis.min_target_nm": CalParam("Nm", 0, 1000, "E", "tuned on bench runs"),
    "diagnosis.sensor_s": CalParam("s", 0, 10, "E", "sensor plausibility debounce"),
    "diagnosis.sensor_margin_bar": CalParam(
        "bar", 0, 60, "E", "p_Cyl above the reduced pressure by this: the sensor, not the oil"
    ),
    "diagnosis.open_pressure_s": CalParam(
        "s", 0, 10, "E", "an open clutch (by its position) that reads this much above its touch pressure this long"
    ),
    "diagnosis.open_pressure_margin_bar": CalParam(
        "bar", 0, 60, "E", "(cold oil drains slowly: an open clutch at -10 degC still holds ~2 bar, below touch)"
    ),
    "diagnosis.open_margin_m": CalParam("m", 0, 0.01, "E", '"open by position": this far before the touch point'),
    "diagnosis.clamp_margin_bar": CalParam(
        "bar", 0, 60, "E", 'position lost: pressure this far above the touch pressure with the plate "open"'
    ),
    "diagnosis.stuck_pressure_bar": CalParam(
        "bar", 0, 60, "E", "position stuck: the pressure moved this much while s_C did not change at all"
    ),
    "diagnosis.stuck_travel_m": CalParam(
        "m", 0, 0.01, "E", "pressure stuck: the plate travelled this far while p_Cyl did not change at all"
    ),
    "diagnosis.reducer_s": CalParam("s", 0, 10, "E", "tuned on bench runs"),
    "diagnosis.reducer_min_bar": CalParam(
        "bar", 0, 60, "E", "reduced pressure outside this band (with the supply up): reducing valve fault"
    ),
    "diagnosis.reducer_max_bar": CalParam("bar", 0, 60, "E", "tuned on bench runs"),
    "diagnosis.supply_ok_bar": CalParam("bar", 0, 100, "E", "the supply is up once above this ..."),
    "diagnosis.supply_min_bar": CalParam("bar", 0, 100, "E", "... and low when below this ..."),
    "diagnosis.supply_s": CalParam("s", 0, 10, "E", "... this long"),
    "diagnosis.speed_s": CalParam("s", 0, 10, "E", "tuned on bench runs"),
    "diagnosis.speed_min_rpm": CalParam("rpm", 0, 8000, "E", "a shaft in gear expected above this ..."),
    "diagnosis.speed_zero_rpm": CalParam("rpm", 0, 8000, "E", "... that reads below this: sensor dropout"),
    "diagnosis.output_min_kmh": CalParam(
        "km/h", 0, 50, "E", "the output sensor reads nothing while the ESC says the car moves this fast"
    ),
    "diagnosis.rail_s": CalParam(
        "s", 0, 10, "E", "a rail driven this long without moving rail_travel_mm: jammed or not synchronising"
    ),
    "diagnosis.rail_travel_mm": CalParam("mm", 0, 20, "E", "tuned on bench runs"),
    "diagnosis.rail_moving_command": CalParam("-", 0, 1, "E", "|S_GA| above this: the rail is being driven"),
    "diagnosis.torque_limit_nm": CalParam("Nm", 0, 1000, "E", "SUPPLY_LOW: the engine's torque is limited to this"),
    "diagnosis.vent_settle_s": CalParam(
        "s", 0, 10, "E", "limp home: the healthy clutch closes only this long after the failed half was vented"
    ),
    "vehicle.wheel_radius_m": CalParam("m", 0.2, 0.5, "Q", "205/55 R16: 0.31 m dynamic radius"),
    "gearbox.rail_of": CalParam(
        "-",
        0,
        3,
        "Q",
        "the rail (0-3: S_GA1-S_GA4) and the direction into each gear: the layout of ../shared/reference/parameters.md",
        "rails",
    ),
}
