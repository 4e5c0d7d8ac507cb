"""The schema of the plant's parameters: unit, physical range, source tag and source of every key.

One row per key of plant/params/*.toml (the files keep their comments; this is what is checked). Ranges are
physical bounds, wide enough for variation studies and corner cases, narrow enough that a typo or a wrong
unit (bar for Pa, mm for m) is caught: e.g. pressures 0.02-20 MPa, friction coefficients of dry linings
0.1-0.6. Tags: Q = stated by a source, C = computed from stated figures, E = estimate (reason given),
S = a setting of the emulator. Sources: ../shared/reference/parameters.md unless noted.
`hil params` prints this table with the values of a parameter file.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any


@dataclass(frozen=True)
class Param:
    unit: str
    lo: float | None  # inclusive; None: no bound (text)
    hi: float | None
    tag: str  # Q, C, E or S (above)
    source: str
    kind: str = "number"  # number, integer, numbers (a list), gears (a list of gear names), text

    def range_text(self) -> str:
        return "" if self.lo is None else f"{self.lo:g} .. {self.hi:g} {self.unit}".rstrip(" -")


SCHEMA: dict[str, Param] = {
    "clutch_model": Param(
        "-", None, None, "S", "'detailed' (hydromechanical) or 'ideal' (first-order capacity lag)", "text"
    ),
    "solver.step_s": Param("s", 1e-5, 0.01, "S", "node tick; the plant is integrated on this grid"),
    "solver.hydraulic_substeps": Param(
        "-",
        1,
        100,
        "S",
        "linearised backward Euler sub-steps per tick (tests/test_plant.py compares with Radau)",
        "integer",
    ),
    "oil.density_kg_m3": Param("kg/m^3", 700, 1000, "Q", "Simscape / Modelica defaults"),
    "oil.bulk_modulus_pa": Param(
        "Pa", 0.5e9, 2.5e9, "Q", "0.8-1.4 GPa; with 0.5 % air it gives the C figures 0.47/1.13/1.36 GPa"
    ),
    "oil.air_fraction": Param("-", 0, 0.2, "Q", "entrained air 0.5 % at atmospheric pressure"),
    "oil.temperature_degc": Param("degC", -40, 150, "E", "at the start (a warm transmission); a state since"),
    "oil.reference_degc": Param("degC", -40, 150, "S", "the hydraulic parameters hold at this temperature"),
    "oil.viscosity_40c_mm2_s": Param("mm^2/s", 5, 200, "E", "synthetic central hydraulic fluid, 18 at 40 degC"),
    "oil.viscosity_100c_mm2_s": Param("mm^2/s", 1, 50, "E", "... 6 at 100 degC (Walther, ASTM D341)"),
    "oil.bulk_modulus_per_k": Param("1/K", 0, 0.02, "E", "oils lose 0.3-0.5 % of their bulk modulus per K"),
    "oil.damping_viscosity_exponent": Param("-", 0, 1, "E", "spool damping, valve lag, seal friction ~ (nu/nu_ref)^n"),
    "oil.mass_kg": Param("kg", 0.1, 20, "E", "fluid in the mechatronic's circuit"),
    "oil.specific_heat_j_per_kg_k": Param("J/(kg K)", 1500, 2500, "Q", "oils 1.8-2.1 kJ/(kg K)"),
    "oil.to_ambient_w_per_k": Param("W/K", 0.01, 100, "E", "the mechatronic's housing to the air"),
    "oil.to_case_w_per_k": Param("W/K", 0, 100, "E", "the mechatronic bolted to the gearbox case"),
    "oil.pump_efficiency": Param("-", 0.1, 1.0, "E", "electric gear pump overall"),
    "oil.p_atm_pa": Param("Pa", 0.5e5, 1.1e5, "S", ""),
    "orifice.discharge_coefficient": Param("-", 0.5, 1.0, "Q", "Modelica hydraulics default"),
    "orifice.p_critical_pa": Param("Pa", 1e3, 1e6, "E", "smoothing of q(dp) at dp = 0, not a physical transition"),
    "orifice.critical_reynolds": Param("-", 5.0, 2000.0, "Q", "Simscape Fluids orifice default 12; Merritt 1967"),
    "orifice.hydraulic_diameter_m": Param("m", 1e-5, 1e-2, "E", "metering slot: 2x a 0.15 mm mean radial opening"),
    "supply.pump_displacement_m3_per_rev": Param("m^3/rev", 1e-7, 1e-4, "E", "small electric gear pump, 1 cm^3/rev"),
    "supply.pump_speed_rpm": Param("rpm", 0, 10000, "E", "brushless motor at rated speed"),
    "supply.pump_volumetric_loss_per_pa": Param("1/Pa", 0, 2e-8, "E", "10 % volumetric loss at 50 bar"),
    "supply.pump_on_below_pa": Param("Pa", 10e5, 200e5, "Q", "SMG-style hysteresis switch, on below 45 bar"),
    "supply.pump_off_above_pa": Param("Pa", 10e5, 200e5, "Q", "40-60 bar supply; off at 55 bar"),
    "supply.accumulator_gas_volume_m3": Param(
        "m^3", 1e-5, 5e-3, "E", "0.3 l accumulator, ~50 cm^3 usable between 45 and 55 bar"
    ),
    "supply.accumulator_precharge_pa": Param("Pa", 1e5, 200e5, "Q", "p0 = 0.9 x p_min = 0.9 x 45 bar"),
    "supply.line_volume_m3": Param("m^3", 1e-7, 1e-3, "E", "supply gallery"),
    "supply.leakage_m3_per_s_pa": Param("m^3/(s Pa)", 0, 1e-10, "E", "2 cm^3/s at 50 bar"),
    "reducing_valve.set_pressure_pa": Param("Pa", 2e5, 50e5, "Q", "the paper, ~16 bar"),
    "reducing_valve.proportional_band_pa": Param("Pa", 1e3, 10e5, "E", "fully open 1 bar below the set point"),
    "reducing_valve.time_constant_s": Param(
        "s", 1e-4, 0.1, "E", "direct-acting spool, a few ms. The Modelica default (10 ms) let the"
    ),
    "reducing_valve.inlet_area_m2": Param("m^2", 1e-8, 1e-4, "E", "sized to fill a clutch in < 100 ms"),
    "reducing_valve.relief_area_m2": Param("m^2", 1e-8, 1e-4, "E", "half the inlet edge: relief only trims overshoot"),
    "reducing_valve.line_volume_m3": Param("m^3", 1e-7, 1e-3, "E", "reduced-pressure gallery of one half"),
    "reducing_valve.leakage_m3_per_s_pa": Param(
        "m^3/(s Pa)", 0, 1e-10, "E", "1 cm^3/s at 16 bar, spool clearances of 3 valves"
    ),
    "clutch_valve.max_area_m2": Param("m^2", 1e-8, 1e-4, "E", "P->A and A->T metering edges"),
    "clutch_valve.overlap": Param("-", 0, 0.5, "E", "5 % positive overlap (normalised spool travel)"),
    "clutch_valve.leak_area_pa_m2": Param("m^2", 0, 1e-5, "E", "clearance P->A inside the overlap"),
    "clutch_valve.leak_area_at_m2": Param(
        "m^2", 0, 1e-5, "E", "larger A->T clearance: a centred spool vents the clutch (normally open)"
    ),
    "clutch_valve.spool_freq_hz": Param("Hz", 5, 1000, "Q", "Modelica spool default, 2nd order"),
    "clutch_valve.passage_length_m": Param("m", 0, 1, "E", "channel-plate passages, gallery-valve-cylinder; 0: none"),
    "clutch_valve.passage_diameter_m": Param("m", 5e-4, 0.02, "E", "4 mm bores: laminar (Hagen-Poiseuille)"),
    "clutch_valve.spool_damping": Param("-", 0.05, 5, "Q", "Modelica spool default, 2nd order"),
    "clutch_valve.spool_velocity_limit_per_s": Param("1/s", 1, 10000, "E", "full travel (-1..1) in 20 ms"),
    "clutch_valve.hysteresis": Param("-", 0, 0.2, "E", "magnetic hysteresis of the solenoid, 2 % of full scale"),
    "clutch_valve.static_friction": Param("-", 0, 0.3, "E", "breakaway 4 % of full scale (stick-slip)"),
    "clutch_valve.coulomb_friction": Param("-", 0, 0.3, "E", "sliding friction 3 % of full scale"),
    "cylinder.area_m2": Param("m^2", 1e-5, 1e-2, "E", "32 mm piston"),
    "cylinder.dead_volume_m3": Param("m^3", 1e-7, 1e-3, "E", "line and chamber dead volume"),
    "cylinder.stroke_m": Param("m", 1e-3, 0.1, "E", "2.64 mm at the plate: touch, cushion and 0.5 mm reserve"),
    "cylinder.mass_kg": Param("kg", 0.01, 10, "E", "piston and rod with the reflected lever and plate masses"),
    "cylinder.seal_coulomb_n": Param("N", 0, 1000, "E", "O-ring seal of a 32 mm piston, ~1 % of the 3 kN at 40 bar"),
    "cylinder.seal_viscous_n_s_per_m": Param(
        "N s/m", 0, 1e5, "E", "seal and oil shear: 17 N at the 0.06 m/s peak fill speed at 80 degC"
    ),
    "cylinder.friction_presliding_m": Param(
        "m", 1e-6, 1e-3, "E", "piston travel over which the seal and disc-spring friction turn over (Dahl model)"
    ),
    "cylinder.leakage_m3_per_s_pa": Param("m^3/(s Pa)", 0, 1e-10, "E", "past a lip seal: 0.2 cm^3/s at 20 bar"),
    "lever1.top_l_ab_m": Param("m", 1e-3, 0.3, "E", "lever arms sized for the 1/7 stroke ratio (paper fig. 5)"),
    "lever1.top_l_bc_m": Param("m", 1e-3, 0.3, "E", "lever arms sized for the 1/7 stroke ratio (paper fig. 5)"),
    "lever1.middle_l_in_m": Param("m", 1e-3, 0.3, "E", "lever arms sized for the 1/7 stroke ratio (paper fig. 5)"),
    "lever1.middle_l_out_m": Param("m", 1e-3, 0.3, "E", "lever arms sized for the 1/7 stroke ratio (paper fig. 5)"),
    "lever2.top1_l_ab_m": Param("m", 1e-3, 0.3, "E", "lever arms sized for the 1/7 stroke ratio (paper fig. 5)"),
    "lever2.top1_l_bc_m": Param("m", 1e-3, 0.3, "E", "lever arms sized for the 1/7 stroke ratio (paper fig. 5)"),
    "lever2.top2_l_ab_m": Param("m", 1e-3, 0.3, "E", "lever arms sized for the 1/7 stroke ratio (paper fig. 5)"),
    "lever2.top2_l_bc_m": Param("m", 1e-3, 0.3, "E", "lever arms sized for the 1/7 stroke ratio (paper fig. 5)"),
    "disc_spring.outer_diameter_m": Param("m", 0.05, 0.5, "E", "fits a 228 mm clutch"),
    "disc_spring.inner_diameter_m": Param(
        "m", 0.02, 0.45, "E", "D/d = 1.54, within DIN 2092's 1.75-2 family scaled to the housing"
    ),
    "disc_spring.thickness_m": Param(
        "m", 2e-4, 0.01, "E", "a return force of 0.83-1.12 kN at the plate; the clamp load comes through the cushion"
    ),
    "disc_spring.cone_height_m": Param(
        "m", 1e-4, 0.02, "E", "h/t = 1.6: rises to a maximum near the touch point, then falls"
    ),
    "disc_spring.youngs_modulus_pa": Param("Pa", 1.5e11, 2.2e11, "Q", "spring steel"),
    "disc_spring.poisson_ratio": Param("-", 0.25, 0.35, "Q", "spring steel"),
    "disc_spring.preload_deflection_m": Param("m", 0, 0.01, "E", "installed deflection at the open clutch"),
    "disc_spring.hysteresis": Param("-", 0, 0.2, "Q", "friction 3-5 % of load"),
    "clutch.touch_point_m": Param("m", 1e-4, 5e-3, "E", "air gap at the pressure plate"),
    "clutch.cushion_linear_n_per_m": Param("N/m", 1e5, 1e8, "E", "lining cushion, ~8 kN at 0.6 mm past touch"),
    "clutch.cushion_quadratic_n_per_m2": Param("N/m^2", 0, 1e12, "E", "progressive cushion"),
    "clutch.surfaces": Param("-", 1, 4, "Q", "z = 2 per disc", "integer"),
    "clutch.mean_radius_m": Param("m", 0.05, 0.2, "Q", "4.4 kN for 250 Nm at mu 0.3, r_m 95 mm"),
    "clutch.ideal_time_constant_s": Param("s", 1e-3, 1, "E", "only for clutch_model = 'ideal'"),
    "clutch.ideal_max_capacity_nm": Param("N m", 10, 2000, "E", "only for clutch_model = 'ideal'"),
    "friction.slip_rad_s": Param("rad/s", 0, 2000, "E", "slip speeds of the friction table", "numbers"),
    "friction.mu_kinetic": Param("-", 0.1, 0.6, "Q", "organic dry 0.30-0.45; mild positive gradient (E)", "numbers"),
    "friction.static_over_kinetic": Param("-", 1.0, 1.5, "Q", "MathWorks DCT example mu_s/mu_k = 0.31/0.30"),
    "friction.fade_start_degc": Param("degC", 100, 500, "E", "organic linings keep their friction to ~250 degC"),
    "friction.fade_full_degc": Param("degC", 150, 700, "E", "full fade"),
    "friction.fade_factor": Param("-", 0.2, 1.0, "E", "friction left at full fade"),
    "friction.judder_gradient_per_rad_s": Param("1/(rad/s)", -0.05, 0.0, "S", "negative friction gradient (judder)"),
    "friction.judder_band_rad_s": Param("rad/s", 0.1, 200, "S", "slip below which the judder gradient acts"),
    "clutch_thermal.plate_mass_kg": Param("kg", 0.5, 20, "E", "pressure plate and half the centre plate"),
    "clutch_thermal.plate_specific_heat_j_per_kg_k": Param("J/(kg K)", 300, 1000, "Q", "cast iron 460-540"),
    "clutch_thermal.housing_mass_kg": Param("kg", 1, 50, "E", "cover, flywheel rim and bell housing share"),
    "clutch_thermal.housing_specific_heat_j_per_kg_k": Param("J/(kg K)", 300, 1000, "E", "steel/aluminium"),
    "clutch_thermal.plate_to_housing_w_per_k": Param("W/K", 0.1, 200, "E", "conduction and radiation"),
    "clutch_thermal.housing_to_air_w_per_k": Param("W/K", 0.1, 200, "E", "natural convection"),
    "clutch_thermal.housing_to_air_w_per_k_per_rad_s": Param("W s/(K rad)", 0, 1, "E", "forced convection"),
    "clutch_thermal.housing_to_case_w_per_k": Param("W/K", 0, 100, "E", "bell housing flange into the gearbox case"),
    "gearbox_thermal.mass_kg": Param("kg", 1, 200, "E", "gears, shafts and case walls that warm with the gear oil"),
    "gearbox_thermal.specific_heat_j_per_kg_k": Param("J/(kg K)", 300, 2500, "E", "steel, aluminium and oil, mixed"),
    "gearbox_thermal.to_air_w_per_k": Param("W/K", 0, 100, "E", "natural convection of ~0.5 m^2 of case"),
    "gearbox_thermal.to_air_w_per_k_per_speed": Param(
        "W/K per (m/s)^0.8", 0, 10, "E", "underbody airflow, h ~ v^0.8 (Incropera eq. 7.38)"
    ),
    "clutch_thermal.start_degc": Param("degC", -40, 300, "E", "a warm transmission"),
    "clutch_thermal.touch_point_expansion_m_per_k": Param("m/K", 0, 5e-6, "E", "cast iron over the plate stack"),
    "clutch_thermal.touch_point_reference_degc": Param("degC", -40, 200, "E", "where clutch.touch_point_m holds"),
    "clutch_thermal.wear_m_per_j": Param("m/J", 0, 1e-11, "E", "~0.5 mm of lining over 10 GJ of friction work"),
    "clutch_thermal.initial_wear_m": Param("m", 0, 3e-3, "S", "lining already worn"),
    "clutch_thermal.lining_limit_degc": Param("degC", 150, 600, "E", "organic lining damage above ~350 degC"),
    "compliance.dmf_primary_inertia_kg_m2": Param("kg m^2", 0.01, 1, "E", "crank and primary flywheel"),
    "compliance.dmf_stiffness_nm_per_rad": Param("Nm/rad", 50, 5000, "E", "DMF arc springs, 5-15 Nm/deg"),
    "compliance.dmf_damping_nm_s_per_rad": Param("Nm s/rad", 0, 50, "E", "about 15 % of critical"),
    "compliance.output_inertia_kg_m2": Param("kg m^2", 0.05, 5, "E", "final drive, differential, at the wheels"),
    "compliance.halfshaft_stiffness_nm_per_rad": Param("Nm/rad", 1000, 100000, "E", "half-shafts and tyres"),
    "compliance.halfshaft_damping_nm_s_per_rad": Param(
        "Nm s/rad", 0, 2000, "E", "about 25 % of critical in 1st (tyres)"
    ),
    "losses.open_clutch_drag_nm": Param("N m", 0, 5, "E", "residual drag of an open dry clutch, 0.2-1 Nm"),
    "losses.churning_viscosity_exponent": Param("-", 0, 1, "E", "churning and windage ~ (nu/nu_ref)^n of the gear oil"),
    "losses.shaft_drag_nm": Param("N m", 0, 5, "E", "bearings and seals of a shaft"),
    "losses.shaft_viscous_nm_s_per_rad": Param("N m s/rad", 0, 0.05, "E", "churning and windage"),
    "losses.shaft_drag_smoothing_rad_s": Param("rad/s", 0.01, 10, "S", "tanh smoothing around standstill"),
    "losses.sync_ring_drag_nm_s_per_rad": Param(
        "N m s/rad", 0, 0.02, "E", "open synchroniser cone's oil film, ~0.1 Nm at 1000 rpm (at the cone)"
    ),
    "losses.sync_ring_drag_viscosity_exponent": Param("-", 0, 1, "E", "film drag ~ (nu/nu_ref)^n"),
    "environment.ambient_degc": Param("degC", -40, 60, "S", "air around the transmission"),
    "gear_actuator.area_m2": Param("m^2", 1e-5, 1e-2, "E", "20 mm double-acting piston"),
    "gear_actuator.max_speed_m_per_s": Param(
        "m/s", 0.01, 2, "E", "neutral to engaged (8.5 mm) in ~45 ms at full command"
    ),
    "gear_actuator.deadband": Param("-", 0, 0.5, "E", "commands below 5 % hold the rail (detent)"),
    "gear_actuator.sync_position_m": Param("m", 1e-4, 0.03, "E", "blocker ring contact"),
    "gear_actuator.engage_position_m": Param("m", 1e-4, 0.03, "E", "dog teeth in mesh beyond this"),
    "gear_actuator.end_position_m": Param("m", 1e-4, 0.03, "E", "engaged end stop"),
    "gear_actuator.neutral_band_m": Param(
        "m", 1e-5, 0.005, "E", "interlock: the other rail of a shaft must be inside this"
    ),
    "gear_actuator.sync_friction": Param("-", 0.05, 0.2, "Q", "typical cone friction"),
    "gear_actuator.sync_cone_radius_m": Param("m", 0.01, 0.15, "E", "cone of a mid-size passenger-car synchroniser"),
    "gear_actuator.sync_cone_angle_deg": Param("deg", 3, 15, "Q", "typical cone angle"),
    **{
        f"gear_actuator.sync_cones.{g}": Param(
            "-", 1, 3, "Q", "Naunheimer 2011 sec. 9.2: triple cone 1st/2nd, double 3rd/R, single the rest", "integer"
        )
        for g in ("1", "2", "3", "4", "5", "6", "7", "R")
    },
    "gear_actuator.release_torque_limit_nm": Param(
        "N m", 0, 500, "E", "dog teeth cannot be pulled out under more torque"
    ),
    "gearbox.ratios.1": Param("-", 0.3, 6, "E", "public 0AM (DQ200) figures, rounded"),
    "gearbox.ratios.2": Param("-", 0.3, 6, "E", "public 0AM (DQ200) figures, rounded"),
    "gearbox.ratios.3": Param("-", 0.3, 6, "E", "public 0AM (DQ200) figures, rounded"),
    "gearbox.ratios.4": Param("-", 0.3, 6, "E", "public 0AM (DQ200) figures, rounded"),
    "gearbox.ratios.5": Param("-", 0.3, 6, "E", "public 0AM (DQ200) figures, rounded"),
    "gearbox.ratios.6": Param("-", 0.3, 6, "E", "public 0AM (DQ200) figures, rounded"),
    "gearbox.ratios.7": Param("-", 0.3, 6, "E", "public 0AM (DQ200) figures, rounded"),
    "gearbox.ratios.R": Param("-", -6, -0.3, "E", "public 0AM (DQ200) figures, rounded"),
    "gearbox.final_drive_a": Param("-", 1.5, 6, "E", "gears 1-4"),
    "gearbox.final_drive_b": Param("-", 1.5, 6, "E", "gears 5-7 and R"),
    "gearbox.final_drive_a_gears": Param("-", None, None, "S", "", "gears"),
    "gearbox.efficiency": Param("-", 0.8, 1.0, "E", "lossy gear-pair option (1.0 = plain)"),
    "gearbox.shaft_inertia_kg_m2": Param("kg m^2", 1e-4, 1, "E", "input shaft with clutch disc"),
    "gearbox.sync_slip_rad_s": Param("rad/s", 0.1, 50, "E", "blocker ring indexes below this slip"),
    "engine.inertia_kg_m2": Param("kg m^2", 0.02, 2, "E", "crank, dual-mass flywheel and clutch housing"),
    "engine.full_load_rpm": Param("rpm", 0, 10000, "E", "full-load curve of a 1.4 l turbo petrol", "numbers"),
    "engine.full_load_nm": Param("N m", 0, 1000, "Q", "250 Nm max input torque (the paper)", "numbers"),
    "engine.friction_offset_nm": Param("N m", 0, 100, "E", "static friction of a 1.4 l petrol engine"),
    "engine.friction_per_rpm_nm": Param("N m/rpm", 0, 0.02, "E", "~23 Nm drag at 6000 rpm"),
    "engine.torque_time_constant_s": Param("s", 1e-3, 1, "E", "manifold filling"),
    "engine.turbo_unboosted_fraction": Param("-", 0, 1, "E", "full-load torque without boost (1: no turbo)"),
    "engine.turbo_time_constant_s": Param("s", 1e-3, 3, "E", "charger spool-up at low engine speed"),
    "engine.turbo_full_boost_rpm": Param("rpm", 500, 8000, "E", "where the boost builds as fast as the manifold"),
    "engine_ecu.gain_error": Param("-", -0.2, 0.2, "E", "production torque models: +-5 % or +-10 Nm"),
    "engine_ecu.offset_nm": Param("N m", -50, 50, "E", "production torque models: +-5 % or +-10 Nm"),
    "engine_ecu.noise_nm": Param("N m", 0, 50, "E", "scatter of the estimate (standard deviation)"),
    "engine_ecu.latency_s": Param("s", 0, 0.2, "E", "10-20 ms from combustion to the bus"),
    "engine_ecu.task_s": Param("s", 1e-3, 0.1, "E", "the ECU's torque task"),
    "engine_ecu.seed": Param("-", 0, 4294967295, "S", "the estimate's noise", "integer"),
    "engine.intervention_time_constant_s": Param("s", 1e-4, 0.5, "E", "spark retard acts within a few firings"),
    "engine.idle_rpm": Param("rpm", 400, 1500, "E", "warm idle of a petrol engine"),
    "engine.idle_kp_per_rpm": Param("1/rpm", 0, 0.1, "E", "idle PI (throttle fraction per rpm)"),
    "engine.idle_ki_per_rpm_s": Param("1/(rpm s)", 0, 1, "E", "tuned with idle_kp_per_rpm for a ~0.5 s idle recovery"),
    "engine.rev_limit_rpm": Param("rpm", 3000, 10000, "E", "end of the full-load curve"),
    "engine.starter_torque_nm": Param("N m", 0, 300, "E", "starter at the crank (gear-reduced)"),
    "engine.start_rpm": Param("rpm", 100, 1000, "E", "combustion takes over"),
    "engine.stall_rpm": Param("rpm", 50, 800, "E", "combustion cannot hold the engine below this"),
    "vehicle.mass_kg": Param("kg", 500, 5000, "E", "mid-size car with driver"),
    "vehicle.wheel_radius_m": Param("m", 0.2, 0.5, "Q", "0.312 m in the MathWorks example"),
    "vehicle.drag_area_m2": Param("m^2", 0.2, 3, "E", "Cd 0.30 x A 2.2 m^2"),
    "vehicle.air_density_kg_m3": Param("kg/m^3", 0.9, 1.4, "Q", "ISA sea level, 15 degC"),
    "vehicle.rolling_resistance": Param("-", 0.005, 0.05, "E", "passenger tyre"),
    "vehicle.rolling_resistance_speed_m_s": Param(
        "m/s", 1e-3, 1.0, "E", "the speed below which rolling resistance fades to zero (tanh)"
    ),
    "vehicle.wheel_inertia_kg_m2": Param("kg m^2", 0.5, 20, "E", "four wheels and half-shafts"),
    "vehicle.max_brake_torque_nm": Param("N m", 0, 20000, "E", "1.0 g at full pedal (mass x g x wheel radius)"),
    "vehicle.hold_brake": Param("-", 0, 1, "E", "ESC hold on HoldReq, fraction of the full brake"),
    "vehicle.hold_max_speed_kmh": Param("km/h", 0, 20, "E", "the ESC's hold brakes a car up to crawling speed"),
    "vehicle.gravity_m_s2": Param("m/s^2", 9.7, 9.9, "S", ""),
    "sensors.noise_pressure_pa": Param("Pa", 0, 5e5, "S", "sensor model: 0 = ideal"),
    "sensors.noise_position_m": Param("m", 0, 1e-3, "S", "sensor model: 0 = ideal"),
    "sensors.noise_speed_rpm": Param("rpm", 0, 100, "S", "sensor model: 0 = ideal"),
    "sensors.offset_pressure_pa": Param("Pa", -5e5, 5e5, "S", "sensor model: 0 = ideal"),
    "sensors.quant_pressure_pa": Param(
        "Pa", 0, 1e5, "S", "0 = off; the DBC's p_Cyl carries 1000 Pa (0.01 bar) per bit, 12 bits, 0-40.95 bar"
    ),
    "sensors.quant_position_m": Param("m", 0, 1e-3, "S", "0 = off"),
    "sensors.quant_speed_rpm": Param(
        "rpm", 0, 100, "S", "0 = off; the DBC carries 0.25 rpm per bit; 100 for 60 teeth counted over 10 ms"
    ),
    "sensors.seed": Param("-", 0, 4294967295, "S", "sensor model: 0 = ideal", "integer"),
}

#: Relations between keys that a physical unit needs: (smaller, larger, why).
ORDER: tuple[tuple[str, str, str], ...] = (
    (
        "supply.accumulator_precharge_pa",
        "supply.pump_on_below_pa",
        "the accumulator must hold oil when the pump starts",
    ),
    ("supply.pump_on_below_pa", "supply.pump_off_above_pa", "the pump switch needs a hysteresis band"),
    ("reducing_valve.set_pressure_pa", "supply.pump_on_below_pa", "a reducing valve cannot raise its supply pressure"),
    ("disc_spring.inner_diameter_m", "disc_spring.outer_diameter_m", "a disc spring's inner diameter is the smaller"),
    ("clutch_valve.coulomb_friction", "clutch_valve.static_friction", "breakaway friction is at least the sliding"),
    ("gear_actuator.sync_position_m", "gear_actuator.engage_position_m", "the blocker ring comes before the dog teeth"),
    ("gear_actuator.engage_position_m", "gear_actuator.end_position_m", "the teeth mesh before the end stop"),
    ("oil.viscosity_100c_mm2_s", "oil.viscosity_40c_mm2_s", "oil thins when hot"),
    ("compliance.dmf_primary_inertia_kg_m2", "engine.inertia_kg_m2", "the primary is part of the engine's inertia"),
    ("engine.stall_rpm", "engine.start_rpm", "combustion takes over above the stall speed"),
    ("engine.start_rpm", "engine.idle_rpm", "idle is above the start speed"),
    ("engine.idle_rpm", "engine.rev_limit_rpm", "the rev limit is above idle"),
    ("friction.fade_start_degc", "friction.fade_full_degc", "fade starts before it is full"),
    ("friction.fade_start_degc", "clutch_thermal.lining_limit_degc", "a lining fades before it is damaged"),
)
GEARS = ("1", "2", "3", "4", "5", "6", "7", "R")


def _is_number(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def _check_value(key: str, value: Any, spec: Param) -> str | None:
    """What is wrong with one value (one line naming the key, the value and the allowed range), or None."""
    if spec.kind == "text":
        return None if isinstance(value, str) else f"{key} = {value!r} must be text"
    if spec.kind == "gears":
        ok = isinstance(value, list) and all(g in GEARS for g in value)
        return None if ok else f"{key} = {value!r} must be a list of gear names {list(GEARS)}"
    items = value if spec.kind == "numbers" else [value]
    if spec.kind == "numbers" and (not isinstance(value, list) or not value):
        return f"{key} = {value!r} must be a list of numbers"
    for v in items:
        if not _is_number(v) or (spec.kind == "integer" and not isinstance(v, int)):
            return f"{key} = {value!r} must be {'an integer' if spec.kind == 'integer' else 'a number'}"
        assert spec.lo is not None and spec.hi is not None
        if not (math.isfinite(v) and spec.lo <= v <= spec.hi):
            return f"{key} = {v!r} is out of range (allowed {spec.range_text()}; source {spec.tag}: {spec.source})"
    return None


def problems(flat: dict[str, Any]) -> list[str]:
    """Every problem of a flattened parameter set against the schema, one line each, most useful first."""
    out = [f"missing parameter {k} ({SCHEMA[k].unit}, {SCHEMA[k].range_text()})" for k in SCHEMA if k not in flat]
    out += [f"unknown parameter {k} (a typo? `hil params` lists the keys)" for k in flat if k not in SCHEMA]
    out += [p for k, v in flat.items() if k in SCHEMA and (p := _check_value(k, v, SCHEMA[k])) is not None]
    if out:
        return out
    for lo_key, hi_key, why in ORDER:
        if not flat[lo_key] < flat[hi_key]:
            out.append(f"{lo_key} = {flat[lo_key]!r} must be below {hi_key} = {flat[hi_key]!r} ({why})")
    slip, mu = flat["friction.slip_rad_s"], flat["friction.mu_kinetic"]
    if len(slip) != len(mu) or slip[0] != 0.0 or any(b <= a for a, b in zip(slip, slip[1:])):
        out.append("friction.slip_rad_s must start at 0, rise and have as many points as friction.mu_kinetic")
    rpm, nm = flat["engine.full_load_rpm"], flat["engine.full_load_nm"]
    if len(rpm) != len(nm) or any(b <= a for a, b in zip(rpm, rpm[1:])):
        out.append("engine.full_load_rpm must rise and have as many points as engine.full_load_nm")
    return out
