"""Physics checks: analytic cases and published ranges (tolerances stated with their reason)."""

import math

import numpy as np
import pytest

from plant.clutch import ClutchSpring, HydromechanicalClutch, LeverMiddleFix, LeverTopFix, capacity, lever_chain
from plant.driveline import GROUND, OUT, S1, Driveline, E, Link, W
from plant.hydraulics import Orifice, ReducingValve, Spool, Supply, effective_bulk_modulus
from plant.model import Plant
from plant.params import load_params

P = load_params("detailed")
ORI = Orifice(P["orifice"]["discharge_coefficient"], P["oil"]["density_kg_m3"], P["orifice"]["p_critical_pa"])
NO_CMD = {"S_CCV1": -1.0, "S_CCV2": -1.0, "S_GA1": 0.0, "S_GA2": 0.0, "S_GA3": 0.0, "S_GA4": 0.0}


def test_lever_topfix_equations_and_work_conservation():
    lv = LeverTopFix(0.04, 0.02)
    s_a, f_a = 0.003, -250.0
    assert lv.position(s_a) == pytest.approx(s_a * 0.02 / 0.06)
    assert lv.force(f_a) == pytest.approx(-f_a * 0.06 / 0.02)
    # the paper's flange convention: f_b = -f_a (...) so the work balance is f_a s_a + f_b s_b = 0
    assert f_a * s_a + lv.force(f_a) * lv.position(s_a) == pytest.approx(0.0, abs=1e-12)


def test_lever_middlefix_conserves_work_and_both_chains_match():
    lv = LeverMiddleFix(0.035, 0.015)
    s_a, f_a = 0.002, 300.0
    assert f_a * s_a + lv.force(f_a) * lv.position(s_a) == pytest.approx(0.0, abs=1e-12)
    r1 = np.prod([x.ratio for x in lever_chain(P["lever1"], 1)])
    r2 = np.prod([x.ratio for x in lever_chain(P["lever2"], 2)])
    assert r1 == pytest.approx(1 / 7) and r2 == pytest.approx(1 / 7)


def test_orifice_turbulent_limit_and_laminar_origin():
    area, dp = 5e-6, 20e5
    q, _ = ORI.flow(area, dp)
    q_turb = 0.62 * area * math.sqrt(2 * dp / 850.0)
    assert q == pytest.approx(q_turb, rel=1e-4)  # p_cr << dp: turbulent formula
    q_small, dq0 = ORI.flow(area, 0.0)
    assert q_small == 0.0 and dq0 > 0  # finite slope at dp = 0: no infinite conductance
    eps = 10.0
    qa, dqa = ORI.flow(area, 1e5)
    assert dqa == pytest.approx((ORI.flow(area, 1e5 + eps)[0] - ORI.flow(area, 1e5 - eps)[0]) / (2 * eps), rel=1e-5)


@pytest.mark.parametrize("p_bar, beta_gpa", [(5, 0.47), (16, 1.13), (50, 1.36)])
def test_effective_bulk_modulus_matches_published_figures(p_bar, beta_gpa):
    beta = effective_bulk_modulus(p_bar * 1e5, 1.4e9, 0.005)
    assert beta / 1e9 == pytest.approx(beta_gpa, rel=0.03)  # 3 %: figures are given to 2 digits


def test_pump_hysteresis_switch_keeps_the_band():
    sup = Supply(P["supply"], P["oil"])
    h, trace, states = 1e-3, [], []
    for _k in range(30000):
        sup.step(h, 30e-6, 0.0)  # a steady 30 cm^3/s draw (the pump gives ~43 at 50 bar after its 10 % loss)
        trace.append(sup.p)
        states.append(sup.pump_on)
    p = np.array(trace[5000:]) / 1e5
    on = np.array(states[5000:])
    assert p.max() <= 55.5 and p.min() >= 44.0  # switching band 45/55 bar, overshoot within one step's flow
    assert on.any() and (~on).any()  # it does switch
    assert np.sum(np.diff(on.astype(int)) == 1) >= 2


def test_reducing_valve_holds_16_bar_with_smaller_ripple():
    red = ReducingValve(P["reducing_valve"], P["oil"], ORI)
    h = 2.5e-4
    ps = []
    for k in range(40000):
        p_sup = 50e5 + 5e5 * math.sin(2 * math.pi * 0.5 * k * h)  # 45..55 bar supply swing
        red.step(h, p_sup, 10e-6, 0.0)
        ps.append(red.p)
    p = np.array(ps[8000:]) / 1e5
    assert p.mean() == pytest.approx(16.0, abs=0.5)
    assert p.max() - p.min() < 0.2 * 10.0  # ripple well under the supply's 10 bar


def test_spool_step_response_second_order():
    prm = dict(
        P["clutch_valve"], static_friction=0.0, coulomb_friction=0.0, hysteresis=0.0, spool_velocity_limit_per_s=1e9
    )
    sp = Spool(prm)
    sp.stuck = False
    h = 1e-5
    xs = [sp.step(h, 0.5) for _ in range(4000)]
    xs = np.array(xs)
    # 80 Hz, damping 0.9: overshoot exp(-pi z / sqrt(1-z^2)) = 0.15 %, 2 % settling ~ 4/(z w) = 8.8 ms
    assert xs.max() <= 0.5 * 1.01
    t_settle = np.flatnonzero(np.abs(xs - 0.5) > 0.01)[-1] * h
    assert 0.004 < t_settle < 0.012


def test_stick_slip_small_step_needs_dither():
    h = 2.5e-4
    still = Spool(P["clutch_valve"])
    for _ in range(4000):
        still.step(h, 0.03)  # below the 4 % breakaway
    assert still.x == 0.0
    dith = Spool(P["clutch_valve"])
    xs = []
    for k in range(8000):
        xs.append(dith.step(h, 0.03 + 0.05 * math.sin(2 * math.pi * 100 * k * h)))
    assert np.mean(xs[4000:]) > 0.005  # with 5 %/100 Hz dither the spool follows the small command


def test_disc_spring_hysteresis_loop_and_touch_point():
    sp = ClutchSpring(P["disc_spring"], P["clutch"])
    s = np.linspace(0, 0.0022, 50)
    load = np.array([sp.force(x, +1) for x in s])
    unload = np.array([sp.force(x, -1) for x in s])
    assert np.all(load > unload)
    h = P["disc_spring"]["hysteresis"]
    assert np.allclose(load - unload, 2 * h * np.array([sp.force(x, 0.0) for x in s]), rtol=1e-9)
    assert 0.03 <= h <= 0.05  # published: friction 3-5 % of the load
    disc = np.array([sp.disc(x) for x in s])
    tp = P["clutch"]["touch_point_m"]
    assert np.all(np.diff(disc[s < tp * 0.8]) > 0)  # rises before the touch point
    assert np.all(np.diff(disc[s > tp * 1.1]) < 0)  # falls after it
    assert sp.clamp(tp * 0.99) == 0.0 and sp.clamp(tp * 1.1) > 0


def test_capacity_formula_published_point():
    # parameters.md: 4.4 kN clamp at mu 0.3, r_m 95 mm, z 2 gives 250 Nm
    assert capacity(4.4e3, 0.3, 2, 0.095) == pytest.approx(250.8, rel=1e-3)


def _clutch_run(cmd, t_end, start=None):
    cl = HydromechanicalClutch(P, 1, ORI) if start is None else start
    h = 2.5e-4
    out = []
    for k in range(int(t_end / h)):
        cl.step(h, cmd, 16e5)
        out.append((k * h, cl.p, cl.plate_position, cl.capacity))
    return cl, np.array(out)


def test_open_loop_fill_builds_300nm_at_16bar_then_drain_opens():
    cl, tr = _clutch_run(1.0, 0.4)
    assert tr[-1, 1] / 1e5 == pytest.approx(16.0, abs=0.3)
    assert np.any(tr[:, 2] > P["clutch"]["touch_point_m"])
    assert tr[-1, 3] >= 300.0
    cl, tr2 = _clutch_run(-1.0, 0.4, cl)
    assert tr2[-1, 3] == 0.0 and tr2[-1, 1] < 0.3e5


def test_implicit_clutch_step_matches_stiff_reference():
    """The sub-stepped linearised backward Euler (step from the parameter file) against scipy Radau."""
    from scipy.integrate import solve_ivp

    cl = HydromechanicalClutch(P, 1, ORI)
    cl.valve.spool.x = 0.6  # fixed spool: the comparison is about the stiff cylinder states
    cl.valve.spool.stuck = True
    cl.valve.spool.f_static = 10.0

    def f(t, y):
        r = cl.rhs(max(y[0], 0.0), max(y[1], 0.0), y[2], 16e5, min(max(y[3], -1.0), 1.0))
        return [r[0], r[1], r[2], r[11]]

    ref = solve_ivp(
        f,
        (0, 0.15),
        [0.0, 0.0, 0.0, 0.0],
        method="Radau",
        rtol=1e-7,
        atol=[1.0, 1e-9, 1e-6, 1e-6],
        t_eval=np.arange(0.0, 0.15, 0.001),
    )
    n_sub = P["solver"]["hydraulic_substeps"]
    h = P["solver"]["step_s"] / n_sub
    got = []
    for k in range(150 * n_sub):
        if k % n_sub == 0:
            got.append((cl.p, cl.s))
        cl.step(h, 0.6, 16e5)
    got = np.array(got)[: len(ref.t)]
    # The pressure spike before the seal breaks away has a time constant of ~0.1 ms, far shorter than a
    # sub-step: skip the first 3 ms. After that: 0.3 bar (2 % of 16 bar) and 0.1 mm of piston travel,
    # the lag of a first-order method; the end state agrees to 0.05 bar.
    assert np.max(np.abs(got[3:, 0] - ref.y[0][3:])) < 0.3e5
    assert np.max(np.abs(got[:, 1] - ref.y[1])) < 1e-4
    assert abs(got[-1, 0] - ref.y[0][-1]) < 0.05e5


def test_locked_clutch_is_one_rigid_inertia():
    j = [0.18, 0.02, 0.02, 140.0]
    dl = Driveline(j)
    dl.w = [100.0, 100.0, 0.0, 100.0 / 15.0]
    k1 = Link(E, S1, capacity=1000.0, static_factor=1.0, stuck=True)
    g1 = Link(S1, W, ratio=15.0, rigid=True)
    h, torque = 1e-3, 100.0
    for _ in range(100):
        dl.step(h, [torque, 0.0, 0.0, 0.0], [k1, g1, Link(W, GROUND)])
    j_total = j[0] + j[1] + j[3] / 15.0**2
    assert dl.w[E] == pytest.approx(100.0 + torque / j_total * 0.1, rel=1e-9)
    assert dl.w[S1] == pytest.approx(dl.w[E]) and dl.w[W] * 15 == pytest.approx(dl.w[E])
    assert k1.stuck  # 1000 Nm capacity never exceeded


def test_slipping_clutch_locks_without_chatter():
    dl = Driveline([0.18, 0.02, 0.02, 140.0])
    dl.w = [200.0, 0.0, 0.0, 0.0]
    k1 = Link(E, S1, capacity=150.0, static_factor=1.03)
    g1 = Link(S1, W, ratio=15.0, rigid=True)
    states = []
    for _ in range(3000):
        dl.step(1e-3, [100.0, 0.0, 0.0, 0.0], [k1, g1, Link(W, GROUND)])
        states.append(k1.stuck)
    first = states.index(True)
    assert all(states[first:])  # once locked, it stays locked: no chatter


def test_no_commands_clutches_stay_open_and_car_does_not_move():
    plant = Plant("detailed", "idle")
    for k in range(8000):
        out = plant.step(k * 1e-3, NO_CMD)
    assert out["T_C1_Cap"] == 0.0 and out["T_C2_Cap"] == 0.0
    # no gear: only the synchroniser rings' oil film drags the output (rolling resistance fades at rest, so a
    # crawl of millimetres per second is what it gives; brakes or a grade of 0.03 % would hold or undo it)
    assert abs(out["v_Vehicle"]) < 0.02
    assert out["n_Engine"] == pytest.approx(800.0, abs=30.0)  # idling
    assert 44.0 <= out["p_Supply"] <= 56.0


def test_nonfinite_and_out_of_range_commands_are_clamped_and_counted():
    plant = Plant("detailed", "idle")
    bad = dict(NO_CMD, S_CCV1=float("nan"), S_CCV2=7.0, S_GA1=float("inf"))
    for k in range(200):
        out = plant.step(k * 1e-3, bad)
    assert all(math.isfinite(v) for v in out.values())
    assert plant.clamped > 0 and plant.nonfinite > 0


def test_ideal_clutch_follows_command_with_first_order_lag():
    from plant.clutch import IdealClutch

    prm = load_params("ideal")
    cl = IdealClutch(prm, 1, ORI)
    tau = prm["clutch"]["ideal_time_constant_s"]
    h = 1e-4
    for _ in range(int(tau / h)):
        cl.step(h, 0.5, 16e5)
    target = 0.5 * prm["clutch"]["ideal_max_capacity_nm"]
    assert cl.capacity / target == pytest.approx(1 - math.exp(-1), abs=0.01)  # 63 % after one time constant


def _settle_supply(plant, t_end=1.5):
    for k in range(int(t_end * 1000)):
        plant.step(k * 1e-3, NO_CMD)
    return int(t_end * 1000)


def test_synchroniser_blocks_until_speeds_match():
    plant = Plant("detailed", "idle")
    k0 = _settle_supply(plant)
    plant.driveline.w[S1] = 100.0  # spinning idle shaft, car nearly at rest: the synchroniser must match speeds
    cmd = dict(NO_CMD, S_GA1=-1.0)
    rail = plant.actuators.rails[0]
    xs, ws = [], []
    ratio = plant.ratio["1"]
    for k in range(k0, k0 + 600):
        slip = plant.driveline.w[S1] - ratio * plant.driveline.w[OUT]  # what the blocker ring sees this step
        plant.step(k * 1e-3, cmd)
        xs.append(rail.x)
        ws.append(slip)
    xs, ws = np.array(xs), np.array(ws)
    x_sync = P["gear_actuator"]["sync_position_m"]
    blocked = np.abs(ws) > P["gearbox"]["sync_slip_rad_s"]
    first_match = int(np.flatnonzero(~blocked)[0])
    # never past the blocker ring before the speeds first matched (after that the light output, on its
    # half-shaft spring, can swing the slip open again while the sleeve already indexes: a real clash risk)
    assert np.all(np.abs(xs[:first_match]) <= x_sync + 1e-9)
    assert rail.engaged == "1"
    assert plant.driveline.w[S1] == pytest.approx(ratio * plant.driveline.w[OUT], abs=1e-9)  # in mesh: rigid
    # sync time against the analytic J dw / T_sync: T_sync from the actuator force at 16 bar on 1st's three
    # cones, referred to the input shaft through 1st's own ratio (the cone slips between idler and hub)
    ga = P["gear_actuator"]
    t_sync = (
        ga["sync_friction"]
        * ga["sync_cone_radius_m"]
        * ga["sync_cones"]["1"]
        / math.sin(math.radians(ga["sync_cone_angle_deg"]))
        * 16e5
        * ga["area_m2"]
        / P["gearbox"]["ratios"]["1"]
    )
    # sync time against J dw / T_sync: the shaft is braked against the gearbox output, which sits on the
    # half-shafts' spring. Held by the car, J is the shaft's; free, J is the shaft and the output reflected in
    # series. The spring's quarter period (~8 ms) lies between: the measured time is bracketed by the two.
    j_shaft = P["gearbox"]["shaft_inertia_kg_m2"]
    j_out = P["compliance"]["output_inertia_kg_m2"] / ratio**2
    held, free = j_shaft * 100.0 / t_sync, j_shaft * j_out / (j_shaft + j_out) * 100.0 / t_sync
    first_sync = np.flatnonzero(~blocked)[0] - np.flatnonzero(np.abs(xs) >= x_sync - 1e-9)[0]
    assert 0.75 * free <= first_sync * 1e-3 <= 1.25 * held  # 25 %: reduced pressure sags while shifting


def test_interlock_one_rail_per_shaft():
    plant = Plant("detailed", "idle")
    k0 = _settle_supply(plant)
    cmd = dict(NO_CMD, S_GA1=-1.0)
    for k in range(k0, k0 + 300):
        plant.step(k * 1e-3, cmd)
    assert plant.actuators.engaged(1) == "1"
    cmd = dict(NO_CMD, S_GA2=1.0)  # try to engage 7th on the same shaft
    for k in range(k0 + 300, k0 + 600):
        plant.step(k * 1e-3, cmd)
    assert abs(plant.actuators.rails[1].x) <= P["gear_actuator"]["neutral_band_m"] + 1e-12
    assert plant.actuators.engaged(1) == "1"


def test_sensor_noise_offset_quantisation_are_configurable():
    prm = load_params("detailed")
    prm["sensors"].update(noise_speed_rpm=5.0, quant_pressure_pa=5e4, offset_pressure_pa=1e4)
    plant = Plant(prm, "idle")
    ref = Plant("detailed", "idle")
    n = []
    for k in range(2000):
        o = plant.step(k * 1e-3, NO_CMD)
        o_ref = ref.step(k * 1e-3, NO_CMD)
        n.append(o["n_Engine"] - o_ref["n_Engine"])
    assert 3.0 < np.std(n[1000:]) < 7.0  # the configured 5 rpm standard deviation
    assert (o["p_Cyl1"] * 1e5 / 5e4) == pytest.approx(round(o["p_Cyl1"] * 1e5 / 5e4), abs=1e-9)


def _free_shaft_loss(plant: Plant, prm: dict, w: float) -> float:
    """Torque (Nm) that holds back input shaft 2 turning at w with the car standing: bearings, seals, churning
    and its four synchroniser rings (cone slip w / i_g, referred to the shaft: c / i_g^2 * w)."""
    lo = prm["losses"]
    rings = sum(lo["sync_ring_drag_nm_s_per_rad"] / prm["gearbox"]["ratios"][g] ** 2 for g in ("2", "4", "6", "R"))
    bearings = lo["shaft_drag_nm"] * math.tanh(w / lo["shaft_drag_smoothing_rad_s"])
    return bearings + lo["shaft_viscous_nm_s_per_rad"] * w + rings * w


@pytest.mark.parametrize("drag", [0.0, 0.2, 1.0])
def test_an_open_clutch_drags_a_free_shaft_towards_the_engine(drag):
    """Both clutches open, no gear engaged, engine idling: the open clutch's drag against the shaft's own losses
    (oil at its reference temperature). If the losses at the engine's speed are below the drag's static value the
    drag sticks and the shaft turns with the engine; otherwise it slips where drag = losses(w)."""
    from scipy.optimize import brentq

    from plant.driveline import S2
    from plant.driveline import P as CRANK

    prm = load_params("detailed", (f"losses.open_clutch_drag_nm={drag}", "oil.temperature_degc=80.0"))
    plant = Plant(prm, "idle")
    for k in range(25000):  # the net torque near the engine's speed is a few hundredths of a Nm: slow
        plant.step(k * 1e-3, NO_CMD)
    w_shaft, w_engine = plant.driveline.w[S2], plant.driveline.w[CRANK]
    assert w_engine > 700 * math.pi / 30
    if drag == 0.0:
        assert w_shaft == pytest.approx(0.0, abs=1e-6)  # nothing turns it
        return
    kinetic = drag  # the clutch's drag is its capacity floor; mu plays no part in it
    if _free_shaft_loss(plant, prm, w_engine) < kinetic:
        assert w_shaft == pytest.approx(w_engine, rel=0.02)
    else:
        expected = brentq(lambda w: _free_shaft_loss(plant, prm, w) - kinetic, 1e-3, w_engine)
        assert w_shaft == pytest.approx(expected, rel=0.02) and w_shaft < 0.9 * w_engine


def test_synchroniser_rings_drag_each_idler_to_its_hub_without_creating_energy():
    """The rings' torques on a free shaft and on the output: zero when the shaft turns at a gear's synchronous
    speed and only that gear's ring is left, and the power they take is the sum of c * cone slip^2 >= 0."""
    plant = Plant("detailed", None)
    c = plant.ring_drag
    rng = np.random.default_rng(1)
    for i, gears in enumerate((("1", "3", "5", "7"), ("2", "4", "6", "R"))):
        for w_s, w_o in rng.uniform(-300, 300, size=(20, 2)):
            t_s, t_o = plant.ring_drag_torques(i, w_s, w_o)
            cone_slips = [(w_s - plant.ratio[g] * w_o) / plant.prm["gearbox"]["ratios"][g] for g in gears]
            loss = c * sum(x * x for x in cone_slips)
            assert -(t_s * w_s + t_o * w_o) == pytest.approx(loss, rel=1e-9)
    # shaft 1 at 3rd's synchronous speed (a car at 20 m/s): 3rd's ring is idle, 1st's pulls it up, 5th's and 7th's
    # down; all three act on the shaft as c / i_g^2 times the gear's own speed difference
    w_o = 20.0 / plant.vehicle.r
    t_s, _ = plant.ring_drag_torques(0, plant.ratio["3"] * w_o, w_o)
    ratios = plant.prm["gearbox"]["ratios"]
    expected = -sum(c / ratios[g] ** 2 * (plant.ratio["3"] - plant.ratio[g]) * w_o for g in ("1", "5", "7"))
    assert t_s == pytest.approx(expected, rel=1e-9)
    assert plant.ring_drag_torques(0, plant.ratio["1"] * w_o, w_o)[0] < 0.0 < plant.ring_drag_torques(0, 0.0, w_o)[0]


def test_cold_oil_drags_the_synchroniser_rings_harder():
    """c(T) = c_ref (nu/nu_ref)^n: at -10 degC the viscosity is ~11x that at 80 degC (Walther through 18/6 mm^2/s)."""
    warm = Plant(load_params("detailed", ("oil.temperature_degc=80.0",)), None)
    cold = Plant(load_params("detailed", ("oil.temperature_degc=-10.0",)), None)
    n = warm.prm["losses"]["sync_ring_drag_viscosity_exponent"]
    ratio = cold.oil.viscosity_ratio() / warm.oil.viscosity_ratio()
    assert 8.0 < ratio < 15.0
    assert cold.ring_drag / warm.ring_drag == pytest.approx(ratio**n, rel=1e-9)


def test_a_table_looked_up_in_any_order_gives_bisects_answer():
    """plant.scenario.Table starts at its last interval (a run's times move on a step at a time): forwards, backwards,
    at random and at the knots (repeated times included) it gives what a bisect from scratch gives, to the bit."""
    import bisect
    import random

    from plant.scenario import Table

    ts = np.array([0.0, 1.0, 2.0, 2.0, 3.5, 10.0])
    vs = np.array([0.0, 5.0, 5.0, 9.0, 1.0, 1.0])
    tab = Table(ts, vs)

    def ref(t: float) -> float:
        tl, vl = ts.tolist(), vs.tolist()
        if t <= tl[0]:
            return vl[0]
        if t >= tl[-1]:
            return vl[-1]
        i = bisect.bisect_right(tl, t)
        return vl[i - 1] + (vl[i] - vl[i - 1]) * (t - tl[i - 1]) / (tl[i] - tl[i - 1])

    rng = random.Random(4)
    queries = [k * 0.001 for k in range(-100, 10_200)]
    queries += queries[::-1] + [rng.uniform(-1.0, 11.0) for _ in range(5000)] + [*ts.tolist(), 2.0, 1.9999999]
    for t in queries:
        assert tab(t) == ref(t), t
