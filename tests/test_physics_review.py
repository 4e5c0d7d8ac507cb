"""The reviewed physics defects, each with the test that would have caught it (issue: physics firmware can trust).

Each test states the defect it guards against; the figures are checked against analytic cases or a fine-step
reference, not against the model's own output.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from plant.clutch import ClutchSpring, HydromechanicalClutch, chain_ratio, lever_chain
from plant.gearbox_thermal import GearboxCase
from plant.hydraulics import Orifice, Spool, laminar_transition_pa, passage_resistance, series_flow
from plant.model import Plant
from plant.oil import Oil, viscosity, walther_constants
from plant.params import load_params
from plant.scenario import Table, load_scenario

P = load_params("detailed")
#: the schema's whole oil temperature range, and between
TEMPERATURES = (-40.0, -20.0, 20.0, 80.0, 120.0)
H_SUB = P["solver"]["step_s"] / P["solver"]["hydraulic_substeps"]


def _damping_factor(temp: float) -> float:
    oil = Oil({**P["oil"], "temperature_degc": temp}, 20.0)
    return oil.viscosity_ratio() ** oil.damping_exponent


@pytest.mark.parametrize("temp", TEMPERATURES)
def test_the_spool_is_stable_at_every_oil_temperature_against_a_ten_times_finer_step(temp):
    """Defect: the spool integrated its damping explicitly; 2 zeta w h reached 2.43 at -30 degC and 3.27 at
    -40 degC, where it chattered and settled at x = 0.07 instead of ~0.43. Now backward Euler on its linear part:
    the plant's sub-step and one ten times finer agree on the path and on where it comes to rest."""
    runs = []
    for h in (H_SUB, H_SUB / 10):
        sp = Spool(P["clutch_valve"])
        sp.zeta *= _damping_factor(temp)
        n = int(round(0.3 / h))
        runs.append(np.array([sp.step(h, 0.47) for _ in range(n)]))
    coarse, fine = runs[0], runs[1][9::10]
    assert 2 * Spool(P["clutch_valve"]).zeta * _damping_factor(temp) * 2 * math.pi * 80 * H_SUB < 4  # the stiff case
    assert np.max(np.abs(coarse - fine)) < 0.03
    assert abs(coarse[-1] - fine[-1]) < 0.01
    # at rest within the stick band of the command after the solenoid's hysteresis
    band = P["clutch_valve"]["static_friction"] + P["clutch_valve"]["hysteresis"]
    assert abs(coarse[-1] - 0.46) < band
    # no chatter: the velocity changes sign at most a few times on the way
    v = np.diff(coarse)
    assert np.sum(np.diff(np.sign(v[np.abs(v) > 1e-6])) != 0) <= 4


def _fill_and_hold(temp: float, substeps: int) -> np.ndarray:
    sets = (f"oil.temperature_degc={temp}", f"solver.hydraulic_substeps={substeps}")
    plant = Plant(load_params("detailed", sets), load_scenario("idle"))
    cmd = {"S_CCV1": -1.0, "S_CCV2": -1.0, "S_GA1": 0.0, "S_GA2": 0.0, "S_GA3": 0.0, "S_GA4": 0.0}
    out = []
    for k in range(2500):
        t = (k + 1) * 1e-3
        cmd["S_CCV1"] = 0.3 if 1.0 <= t < 2.0 else (0.05 if t >= 2.0 else -1.0)
        o = plant.step(t, cmd)
        out.append((o["p_Cyl1"], o["s_C1"]))
    return np.array(out)


@pytest.mark.slow
@pytest.mark.parametrize("temp", TEMPERATURES)
def test_the_whole_hydraulics_agree_with_a_ten_times_finer_step(temp):
    """A fill (S_CCV 0.3) and a hold at the plant's 2 sub-steps per tick against 20: every stiff state (spool,
    cylinder, reducing valve, supply) is integrated stably from -40 to 120 degC. The cylinder pressure within
    1 bar of 16 (the last of it the spool's stick-slip landing on another point of its band when hot), the plate
    within 0.05 mm."""
    coarse, fine = _fill_and_hold(temp, 2), _fill_and_hold(temp, 20)
    assert np.max(np.abs(coarse[1000:, 0] - fine[1000:, 0])) < 1.0
    assert np.max(np.abs(coarse[:, 1] - fine[:, 1])) < 5e-5
    assert coarse[1990, 0] > 14.5  # the fill reaches the reduced pressure even at -40 degC


def test_the_orifice_is_laminar_below_its_critical_reynolds_number():
    """Defect: the laminar-turbulent transition (a 0.2 bar smoothing value) was scaled with nu^2: 59 bar at -20
    degC, so cold orifices stayed laminar over almost the whole working range. Now from the Reynolds number of
    the jet, dp_cr = rho/2 (Re_cr nu / (Cd d_h))^2: at that dp the turbulent law's jet has exactly Re_cr."""
    ori, oil = P["orifice"], P["oil"]
    rho, cd, d_h, re_cr = oil["density_kg_m3"], ori["discharge_coefficient"], ori["hydraulic_diameter_m"], 12.0
    a, b = walther_constants(oil["viscosity_40c_mm2_s"], oil["viscosity_100c_mm2_s"])
    for temp in TEMPERATURES:
        nu = viscosity(temp, a, b) * 1e-6
        dp = laminar_transition_pa(nu, rho, cd, d_h, re_cr)
        u = cd * math.sqrt(2 * dp / rho)  # the jet's velocity at that drop
        assert u * d_h / nu == pytest.approx(re_cr, rel=1e-9)
    cold = laminar_transition_pa(viscosity(-20.0, a, b) * 1e-6, rho, cd, d_h, ori["critical_reynolds"])
    assert cold < 1e5  # under 1 bar at -20 degC (it was 59 bar)
    plant = Plant(load_params("detailed", ("oil.temperature_degc=-40",)), "idle")
    assert math.sqrt(plant.orifice.p_cr2) > ori["p_critical_pa"]  # cold: the Reynolds limit is the larger


def test_the_passages_are_hagen_poiseuille_and_the_series_flow_solves_both_drops():
    """The valve's passages: laminar, dp = 128 mu L q / (pi d^4); in series with the turbulent orifice, the flow
    satisfies dp = R q + (q / K)^2 exactly and is laminar (q = dp / R) near zero."""
    r = passage_resistance(0.1, 0.004, 850.0, 1e-5)
    assert r == pytest.approx(128 * 850.0 * 1e-5 * 0.1 / (math.pi * 0.004**4))
    k = Orifice(0.62, 850.0, 2e4).k * 2e-6
    for dp in (-5e5, -1e3, 10.0, 1e4, 16e5):
        q, dq = series_flow(k, r, dp)
        assert r * q + q * abs(q) / (k * k) == pytest.approx(dp, rel=1e-9, abs=1e-9)
        eps = abs(dp) * 1e-6 + 1e-6
        num = (series_flow(k, r, dp + eps)[0] - series_flow(k, r, dp - eps)[0]) / (2 * eps)
        assert dq == pytest.approx(num, rel=1e-5)
    assert series_flow(k, r, 1e-3)[1] == pytest.approx(1.0 / r, rel=1e-3)


def test_synchroniser_torque_is_referred_through_the_gear_and_multi_cone_on_the_low_gears():
    """Defect: the cone torque (57 Nm at 16 bar on 3 cm^2 for a triple cone) went into the sync link at the
    input shaft unreferred, so 1st, 2nd and R synchronised 2.3-4.5x too fast; every gear had the triple cone."""
    plant = Plant("detailed", "idle")
    ga, gb = P["gear_actuator"], P["gearbox"]
    per_cone = ga["sync_friction"] * ga["sync_cone_radius_m"] / math.sin(math.radians(ga["sync_cone_angle_deg"]))
    cones = ga["sync_cones"]
    assert cones["1"] == cones["2"] == 3 and cones["3"] == 2 and cones["7"] == 1  # Naunheimer 2011, sec. 9.2
    rail = plant.actuators.rails[0]  # 1/3
    rail.x, rail.force = -ga["sync_position_m"], 16e5 * ga["area_m2"]
    gear, t_cone = plant.actuators.syncing(1)
    assert gear == "1" and t_cone == pytest.approx(per_cone * 3 * 16e5 * ga["area_m2"])
    plant._couple_links()
    sl = plant.sync_links[0]
    assert sl.capacity == pytest.approx(t_cone / gb["ratios"]["1"])  # at the input shaft
    assert sl.ratio == pytest.approx(plant.ratio["1"])


def test_disc_spring_and_seal_friction_agree_with_their_stated_values():
    """Defect: the disc spring gave 0.8-1.1 kN where param_schema.py said ~4 kN, and the seal gave 70 N at fill
    speed where its comment said "a few N". The comments now state what the model gives."""
    from plant.param_schema import SCHEMA

    sp = ClutchSpring(P["disc_spring"], P["clutch"])
    s = np.linspace(0.0, P["clutch"]["touch_point_m"] + 0.6e-3, 60)
    disc = np.array([sp.disc(x) for x in s])
    assert 0.8e3 < disc.min() and disc.max() < 1.15e3  # "0.83-1.12 kN at the plate"
    assert "0.83-1.12 kN" in SCHEMA["disc_spring.thickness_m"].source
    assert "17 N at the 0.06 m/s" in SCHEMA["cylinder.seal_viscous_n_s_per_m"].source
    assert P["cylinder"]["seal_viscous_n_s_per_m"] * 0.057 == pytest.approx(17.0, abs=0.5)
    r = chain_ratio(lever_chain(P["lever1"], 1))
    assert r == pytest.approx(1 / 7)


def test_the_hysteresis_band_holds_at_rest_and_on_a_slow_ramp():
    """Defect: the disc-spring and seal friction scaled with tanh(v): at rest and on slow ramps the +-4 % band
    vanished. Now a Dahl element: the friction keeps its direction at rest, so a clutch engaged and held keeps its
    clamp while the pressure falls inside the band, 2 F / A, and lets go only beyond it. A frictionless piston
    (the same clutch with no hysteresis and no seal friction) loses clamp at once."""
    ori = Orifice(P["orifice"]["discharge_coefficient"], P["oil"]["density_kg_m3"], P["orifice"]["p_critical_pa"])
    cl = HydromechanicalClutch(P, 1, ori)
    free = HydromechanicalClutch(P, 1, ori)
    free.spring.hyst, free.f_c = 0.0, 0.0
    h = 2.5e-4

    def settle(c: HydromechanicalClutch, p_red: float, seconds: float = 0.5) -> float:
        for _ in range(int(seconds / h)):
            c.step(h, 1.0, p_red)  # valve open: the cylinder follows the supplied pressure
        return c.capacity

    p_up = 8e5
    cap_up, free_up = settle(cl, p_up), settle(free, p_up)
    assert cl.dahl == pytest.approx(1.0, abs=1e-3) and abs(cl.v) < 1e-6  # at rest, friction still engaging-way
    f_el = cl.spring.elastic(cl.plate_position)[0]
    band = 2 * (cl.r * f_el * cl.spring.hyst + cl.f_c) / cl.area  # Pa
    assert 0.5e5 < band < 3e5  # about +-4 % of the load and the seal
    cap_in, free_in = settle(cl, p_up - 0.6 * band), settle(free, p_up - 0.6 * band)
    assert free_up - free_in > 20.0  # without friction: tens of Nm lost
    assert abs(cap_up - cap_in) < 0.15 * (free_up - free_in)  # with it: held (but for its pre-sliding travel)
    cap_out = settle(cl, p_up - 1.5 * band)
    assert cap_up - cap_out > 0.3 * (free_up - free_in) and cl.dahl < 0.0  # beyond the band it lets go


def test_the_car_rolls_back_on_half_a_percent_with_the_brakes_released():
    """Defect: rolling resistance acted as a friction to ground, so a car released at a standstill stayed put on
    any grade below 1.2 %. A tyre resists rolling, not standing: on 0.5 % it rolls back."""
    from plant.vehicle import Vehicle

    v = Vehicle(P["vehicle"])
    assert v.rolling_torque(0.0, 0.5) == 0.0 and v.friction_capacity(0.0) == 0.0
    fast = v.rolling_torque(10.0, 0.0)
    assert fast == pytest.approx(P["vehicle"]["rolling_resistance"] * v.m * v.g * v.r, rel=1e-3)
    assert v.rolling_torque(-10.0, 0.0) == pytest.approx(-fast)
    # the car alone on 0.5 % (no gear: the idle scenario with a grade), brakes released
    plant = Plant("detailed", "idle")
    plant.scenario.grade_pct = Table(np.array([0.0]), np.array([0.5]))
    cmd = {"S_CCV1": -1.0, "S_CCV2": -1.0, "S_GA1": 0.0, "S_GA2": 0.0, "S_GA3": 0.0, "S_GA4": 0.0}
    x = 0.0
    for k in range(10_000):
        out = plant.step(k * 1e-3, cmd)
        x += out["v_Vehicle"] / 3.6 * 1e-3
    assert out["v_Vehicle"] < 0.0 and x < -0.1  # rolled back by more than 10 cm in 10 s
    # and 1.0 g of brake at full pedal, as its comment says
    assert v.t_brake_max / v.r / (v.m * v.g) == pytest.approx(1.0, abs=0.01)


def test_the_gearbox_case_balance_has_its_analytic_steady_state_and_time_constant():
    """The case lump: C dT/dt = P - G(v) (T - T_amb); its steady state P / G and its time constant C / G, and
    the forced convection growing with v^0.8."""
    prm = P["gearbox_thermal"]
    case = GearboxCase(prm, 20.0, 20.0)
    g0 = case.conductance_to_air(0.0)
    g30 = case.conductance_to_air(30.0)
    assert g0 == prm["to_air_w_per_k"] and g30 == pytest.approx(g0 + prm["to_air_w_per_k_per_speed"] * 30**0.8)
    tau = case.capacity / g30
    for _ in range(int(tau)):  # one time constant at 1 s steps of 400 W at 108 km/h
        case.step(1.0, 400.0, 0.0, 30.0)
    steady = 400.0 / g30
    assert case.temp - 20.0 == pytest.approx(steady * (1 - math.exp(-1)), rel=0.02)
    for _ in range(int(20 * tau)):
        case.step(1.0, 400.0, 0.0, 30.0)
    assert case.temp - 20.0 == pytest.approx(steady, rel=1e-3)


def test_the_gearbox_losses_heat_the_case_and_the_oil_follows_it():
    """Defect: the oil's only source was the pump and its only sink 2 W/K to the air; the mesh and bearing losses
    never reached it. Now the losses the driveline takes (its drags times their speeds) go into the case, and the
    mechatronic's oil is coupled to the case."""
    plant = Plant(load_params("detailed", ("oil.temperature_degc=20", "environment.ambient_degc=20")), "upshift")
    from tcu_stub.tcu import Tcu

    tcu = Tcu()
    inputs: dict[str, float] = {}
    for k in range(20_000):  # 20 s of the up-shift scenario, stub in the loop at its own task period
        t = (k + 1) * 1e-3
        out = plant.step(t, inputs)
        if k % 2 == 0:
            inputs = dict(tcu.step(t, out, frozenset()))
    assert plant.p_gearbox > 50.0  # hundreds of W at speed: mesh, bearings, churning
    assert plant.case.temp > 20.5 and plant.oil.temp > 20.0


def test_the_sensor_comments_state_the_dbc_resolution():
    """Defect: the speed-sensor and pressure-resolution comments did not match the DBC (a 0-80 bar sensor where
    p_Cyl spans 0-40.95 bar, 15 rpm for a 60-tooth wheel "at 1 ms", which resolves 1000 rpm)."""
    from hil.can.contract import Contract
    from plant.param_schema import SCHEMA

    db = Contract.load().db
    p_cyl = db.get_message_by_name("MECH_Clutch").get_signal_by_name("p_Cyl1")
    n_shaft = db.get_message_by_name("MECH_Speeds").get_signal_by_name("n_Shaft1")
    assert p_cyl.scale * 1e5 == pytest.approx(1000.0) and p_cyl.length == 12
    assert "1000 Pa (0.01 bar) per bit, 12 bits, 0-40.95 bar" in SCHEMA["sensors.quant_pressure_pa"].source
    assert n_shaft.scale == 0.25 and "0.25 rpm per bit" in SCHEMA["sensors.quant_speed_rpm"].source
    one_tooth_in_10ms_rpm = (1 / 60) / 0.010 * 60  # a revolution's 60th in 10 ms, in rev/min
    assert one_tooth_in_10ms_rpm == pytest.approx(100.0)


def test_the_validation_figures_that_need_no_run_hold_against_their_sources(tmp_path):
    """`hil validate` (docs/validation.md): the figures measured on the plant's parts alone, each within its
    source's range or the estimate it is held to, each row with the command that reproduces it."""
    from hil.tools.validation import validate

    rows = validate(tmp_path, ["sync_times", "shuffle", "engine_response"])
    assert len(rows) == 3 and all(r.ok for r in rows), [(r.what, r.model) for r in rows]
    assert all(r.command.startswith("hil validate --figure ") for r in rows)
    assert (tmp_path / "validation.md").read_text().count("| yes |") == 3


def test_the_engine_ecu_reports_its_estimate_late_held_between_its_tasks():
    """Defect: T_Engine was the model's exact torque. The ECU's estimate: (1 + gain) x the torque of latency_s
    ago + offset (+ noise), refreshed every task_s and held between; no offset while the engine is off."""
    from plant.engine_ecu import TorqueEstimate

    prm = {"gain_error": 0.05, "offset_nm": 10.0, "noise_nm": 0.0, "latency_s": 0.015, "task_s": 0.01, "seed": 1}
    est = TorqueEstimate(prm, 1e-3)
    got = [est.step(0.0 if k < 100 else 100.0, True) for k in range(200)]  # a 100 Nm step at step 100
    assert got[0] == 10.0 and got[110] == 10.0  # at 110 ms the task sees the torque of 95 ms: still 0
    assert got[119] == 10.0 and got[120] == pytest.approx(1.05 * 100.0 + 10.0)  # 120 ms sees 105 ms: the step
    assert len(set(got[120:130])) == 1  # held until the next task
    off = TorqueEstimate(prm, 1e-3)
    assert off.step(-5.0, False) == pytest.approx(1.05 * 0.0)  # latency: the ring still holds zeros
    noisy = TorqueEstimate({**prm, "noise_nm": 2.0, "latency_s": 0.0}, 1e-3)
    vals = np.array([noisy.step(100.0, True) for _ in range(20_000)])[::10]
    assert np.mean(vals) == pytest.approx(115.0, abs=0.1) and np.std(vals) == pytest.approx(2.0, rel=0.1)


def test_the_stub_raises_its_clamped_pressure_gain_as_the_oil_it_is_told_of_cools():
    """The cold valve is slower and its loop gain lower: the ACTIVE gain follows T_Oil (received) through the
    calibration's table, held at its ends; fill gain untouched."""
    from tcu_stub.calibration import load_calibration
    from tcu_stub.clutch_control import ClutchController

    cal = load_calibration()
    c = ClutchController(cal)
    kp, temps, factors = (
        cal.inner_loop.kp_per_bar,
        cal.inner_loop.oil_temperature_degc,
        cal.inner_loop.active_gain_factor,
    )
    for temp, factor in zip(temps, factors, strict=True):
        c.set_oil_temperature(temp)
        assert c.kp_active == pytest.approx(kp * factor)
    c.set_oil_temperature(-60.0)
    assert c.kp_active == pytest.approx(kp * factors[0])
    c.set_oil_temperature(80.0)
    assert c.kp_active == pytest.approx(kp) and c.kp_fill == cal.inner_loop.fill_kp_per_bar
    c.set_oil_temperature(-35.0)  # between -40 (x2.0) and -30 (x1.5)
    assert c.kp_active == pytest.approx(kp * 1.75)
