"""Lining friction over slip and temperature, the clutch's thermal lumps and the moving touch point, against
analytic cases."""

from __future__ import annotations

import math

import numpy as np
import pytest

from plant.friction import LiningFriction
from plant.params import load_params
from plant.thermal import ClutchThermal

PRM = load_params("detailed")


def _thermal(**over) -> ClutchThermal:
    """The clutch lumps alone: no conduction into the gearbox case unless a test gives it (the case at 20 degC)."""
    prm = {**PRM["clutch_thermal"], "housing_to_case_w_per_k": 0.0, **over}
    return ClutchThermal(prm, ambient_c=20.0)


def test_friction_follows_its_table_and_fades_linearly():
    f = LiningFriction(PRM["friction"])
    slips, mus = PRM["friction"]["slip_rad_s"], PRM["friction"]["mu_kinetic"]
    for x, mu in zip(slips, mus):
        assert f.kinetic(x, 100.0) == pytest.approx(mu)
        assert f.kinetic(-x, 100.0) == pytest.approx(mu)  # symmetric in the slip's sign
    mid = 0.5 * (slips[1] + slips[2])
    assert f.kinetic(mid, 100.0) == pytest.approx(0.5 * (mus[1] + mus[2]))
    start, full, factor = f.fade_start, f.fade_full, f.fade_factor
    assert f.fade(start) == 1.0 and f.fade(full) == pytest.approx(factor) and f.fade(2 * full) == factor
    assert f.fade(0.5 * (start + full)) == pytest.approx(0.5 * (1.0 + factor))


def test_a_negative_gradient_raises_friction_at_low_slip():
    f = LiningFriction({**PRM["friction"], "judder_gradient_per_rad_s": -0.002, "judder_band_rad_s": 20.0})
    nominal = LiningFriction(PRM["friction"])
    assert f.kinetic(0.0, 80.0) == pytest.approx(nominal.kinetic(0.0, 80.0) + 0.04)
    assert f.kinetic(20.0, 80.0) == pytest.approx(nominal.kinetic(20.0, 80.0))
    assert f.kinetic(5.0, 80.0) > f.kinetic(15.0, 80.0) - (nominal.kinetic(15.0, 80.0) - nominal.kinetic(5.0, 80.0))


def test_without_conduction_the_plate_stores_the_slip_energy_exactly():
    th = _thermal(plate_to_housing_w_per_k=1e-9, start_degc=20.0)
    c = PRM["clutch_thermal"]["plate_mass_kg"] * PRM["clutch_thermal"]["plate_specific_heat_j_per_kg_k"]
    for _ in range(1000):  # 10 kW for 1 s into clutch 1
        th.step(1e-3, (10_000.0, 0.0), 0.0, 20.0)
    assert th.plate[0] - 20.0 == pytest.approx(10_000.0 / c, rel=1e-5)
    assert th.plate[1] == pytest.approx(20.0, abs=1e-3)


def test_constant_power_settles_at_the_series_conductances():
    """Steady state: P = G_p (T_p - T_h) and 2P... here one plate heated: T_h - T_a = P / G_air."""
    g_air = PRM["clutch_thermal"]["housing_to_air_w_per_k"]
    gp = PRM["clutch_thermal"]["plate_to_housing_w_per_k"]
    th = _thermal(housing_to_air_w_per_k_per_rad_s=0.0, start_degc=20.0)
    for _ in range(40_000):
        th.step(1.0, (30.0, 0.0), 0.0, 20.0)  # backward Euler: large steps converge to the exact steady state
    assert th.housing - 20.0 == pytest.approx(30.0 / g_air, rel=1e-4)
    assert th.plate[0] - th.housing == pytest.approx(30.0 / gp, rel=1e-4)
    assert th.plate[1] == pytest.approx(th.housing, rel=1e-6)  # the unheated plate at the housing's


def test_the_spinning_clutch_cools_faster():
    still, spinning = _thermal(start_degc=200.0), _thermal(start_degc=200.0)
    for _ in range(600):
        still.step(1.0, (0.0, 0.0), 0.0, 20.0)
        spinning.step(1.0, (0.0, 0.0), 3000 * math.pi / 30, 20.0)
    assert 20.0 < spinning.housing < still.housing < 200.0


def test_the_touch_point_moves_earlier_when_hot_and_later_when_worn():
    th = _thermal(start_degc=PRM["clutch_thermal"]["touch_point_reference_degc"])
    assert th.touch_point_shift(0) == 0.0
    th.plate[0] += 100.0
    assert th.touch_point_shift(0) == pytest.approx(-100.0 * PRM["clutch_thermal"]["touch_point_expansion_m_per_k"])
    worn = _thermal(initial_wear_m=0.3e-3, start_degc=PRM["clutch_thermal"]["touch_point_reference_degc"])
    assert worn.touch_point_shift(1) == pytest.approx(0.3e-3)
    rate = PRM["clutch_thermal"]["wear_m_per_j"]
    worn.step(1e-3, (0.0, 1e6), 0.0, 20.0)  # 1 kJ of friction work
    assert worn.wear[1] - 0.3e-3 == pytest.approx(rate * 1e3)


def test_a_launch_heats_clutch_1_and_the_plant_publishes_it(tmp_path):
    from hil.can.contract import Contract
    from hil.runtime.run_spec import RunSpec
    from hil.runtime.session import run_in_virtual_time
    from hil.traces.reader import decode_trace, read_candump

    run_in_virtual_time(RunSpec("launch", tmp_path, plots=False, duration=6.0))
    th = decode_trace(Contract.load(), read_candump(tmp_path / "trace.log"))["HIL_Thermal"]
    start = PRM["clutch_thermal"]["start_degc"]
    assert th["T_Plate1"][0] == pytest.approx(start, abs=0.25)
    assert th["T_Plate1"].max() > start + 5.0  # the launch slips K1
    assert abs(th["T_Plate2"].max() - start) < th["T_Plate1"].max() - start
    assert th["s_Touch1"].min() < PRM["clutch"]["touch_point_m"]  # hot: earlier


def test_walther_passes_through_the_data_sheet_points_and_thickens_when_cold():
    from plant.oil import viscosity, walther_constants

    nu40, nu100 = PRM["oil"]["viscosity_40c_mm2_s"], PRM["oil"]["viscosity_100c_mm2_s"]
    a, b = walther_constants(nu40, nu100)
    assert viscosity(40.0, a, b) == pytest.approx(nu40, rel=1e-9)
    assert viscosity(100.0, a, b) == pytest.approx(nu100, rel=1e-9)
    temps = [-30.0, -10.0, 20.0, 80.0, 120.0]
    nus = [viscosity(t, a, b) for t in temps]
    assert all(x > y for x, y in zip(nus, nus[1:]))  # monotone
    assert nus[0] > 20 * nus[3]  # an order of magnitude and more from warm to -30 degC


def test_the_oil_warms_towards_its_steady_state_and_sets_the_hydraulics():
    from plant.model import Plant
    from plant.oil import Oil

    oil = Oil({**PRM["oil"], "temperature_degc": 20.0}, ambient_c=20.0)
    g, eta = PRM["oil"]["to_ambient_w_per_k"] + PRM["oil"]["to_case_w_per_k"], PRM["oil"]["pump_efficiency"]
    for _ in range(20_000):
        into_case = oil.step(1.0, 50.0, 20.0)  # 50 W of hydraulic power for long enough, the case at 20 degC
    assert oil.temp - 20.0 == pytest.approx(50.0 / eta / g, rel=1e-4)
    assert into_case == pytest.approx(PRM["oil"]["to_case_w_per_k"] * (oil.temp - 20.0))
    cold = Plant(load_params("detailed", ("oil.temperature_degc=-10.0",)), "idle")
    warm = Plant("detailed", "idle")
    r = cold.oil.viscosity_ratio()
    assert r > 5 and warm.oil.viscosity_ratio() == pytest.approx(1.0)
    # the orifice: laminar below its critical Reynolds number, never below the smoothing value
    ori = PRM["orifice"]
    assert math.sqrt(warm.orifice.p_cr2) == ori["p_critical_pa"]
    p_re = (
        0.5
        * PRM["oil"]["density_kg_m3"]
        * (
            ori["critical_reynolds"]
            * cold.oil.viscosity_m2_s()
            / (ori["discharge_coefficient"] * ori["hydraulic_diameter_m"])
        )
        ** 2
    )
    assert math.sqrt(cold.orifice.p_cr2) == pytest.approx(max(p_re, ori["p_critical_pa"]))
    # the passages: laminar, their resistance ~ nu
    assert cold.clutches[0].valve.r_line == pytest.approx(warm.clutches[0].valve.r_line * r)
    assert cold.clutches[0].c_leak == pytest.approx(warm.clutches[0].c_leak / r)  # laminar leakage ~ 1/nu
    assert cold.reducers[0].tau > warm.reducers[0].tau and cold.clutches[0].beta > warm.clutches[0].beta


@pytest.mark.slow
def test_cold_oil_fills_slower_than_hot(tmp_path):
    """Pre-fill times at -20, 80 and 110 degC: cold visibly slower, all within what fill sources give (parameters.md:
    120-260 ms for a warm wet unit; a cold fill may take longer, and the TCU's timeout factor allows 2.5x)."""
    from hil.runtime.run_spec import RunSpec
    from hil.runtime.session import run_in_virtual_time

    prefill = {}
    for temp in (-20.0, 80.0, 110.0):
        amb = min(temp, 40.0)
        sets = (f"oil.temperature_degc={temp}", f"environment.ambient_degc={amb}", f"clutch_thermal.start_degc={temp}")
        rep = run_in_virtual_time(RunSpec("upshift", tmp_path / str(temp), plots=False, duration=10.0, sets=sets))
        prefill[temp] = np.mean([s["prefill_s"] for s in rep["shifts"] if s["completed"]])
    # cold: slower by the laminar passages and the stiffer spool and seals (no published figure: docs/validation.md)
    assert prefill[-20.0] > 1.05 * prefill[80.0] and prefill[110.0] <= prefill[80.0] + 0.002
    assert 0.08 < prefill[110.0] and prefill[-20.0] < 0.3
