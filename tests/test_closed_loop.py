"""The main job: the paper's up-shift run in virtual time, its report, and `hil analyze` on its trace."""

import json

import numpy as np
import pytest

from hil.analysis.analyze import analyze
from hil.runtime.run_spec import RunSpec
from hil.runtime.session import run_in_virtual_time

pytestmark = pytest.mark.xdist_group("test_closed_loop")  # its module fixture runs once: keep its tests on one worker


def _decoded(out):
    from hil.can.contract import Contract
    from hil.traces.reader import decode_trace, read_candump

    return decode_trace(Contract.load(), read_candump(out / "trace.log"))


@pytest.fixture(scope="module")
def upshift(tmp_path_factory):
    out = tmp_path_factory.mktemp("upshift")
    report = run_in_virtual_time(RunSpec("upshift", out, plots=True))
    return out, report


@pytest.mark.slow
def test_upshift_run_reaches_seventh_with_good_shifts(upshift):
    out, rep = upshift
    assert rep["acceptance"] == {"passed": True, "failures": []}  # judged from the plant's side (tests/test_judge.py)
    shifts = rep["shifts"]  # every requested shift: none filtered out
    assert [(s["from_gear"], s["to_gear"], s["completed"]) for s in shifts] == [
        (str(g), str(g + 1), True) for g in range(1, 7)
    ]
    assert rep["final_gear"] == "7" and rep["final_gear_claimed"] == "7"
    for s in shifts:
        assert s["duration_s"] < 1.0 and s["prefill_s"] < 0.3 and s["findings"] == []
        assert 0.6 < s["min_output_torque_ratio"] <= 1.0  # the torque hole alone, the gear step removed
        # 5 Hz low-pass; 1->2 is the roughest: 36 m/s^3 with the half-shafts and the dual-mass flywheel (was 20 rigid)
        assert s["peak_jerk_mps3"] < 45.0
    assert rep["e2e_errors"] == 0 and rep["timeouts"] == 0 and rep["held_nan"] == 0 and rep["plant_nonfinite"] == 0
    assert rep["engine_stalls"] == 0
    status = _decoded(out)["TCU_Status"]
    assert not status["TcuFault"].any() and not status["TcuReaction"].any()  # no fault: none diagnosed
    assert max(rep["cylinder_pressure_bar"].values()) <= 16.0 + 1.0
    # reduced pressures steadier than the supply (the paper): within the 1 bar proportional band above the 16 bar
    # set point (+0.5 bar) but for the spike of a few ms when a gear rail stops (its flow ends at once, the valve
    # closes with its 3 ms lag), which a 20 ms sample catches or not: at most 0.5 % of the samples above, none
    # above 25 bar; and at most 9 bar of droop (a rail stroking, 60 cm^3/s, while its half's clutch fills)
    sup = _decoded(out)["MECH_Supply"]
    for k in ("K1", "K2"):
        p_red = sup[f"p_Red{k[1]}"][sup["t"] > 2.0]
        assert 7.0 <= rep["reduced_pressure_bar"][k]["min"] and rep["reduced_pressure_bar"][k]["max"] <= 25.0
        assert np.mean(p_red > 17.5) <= 0.005, k
        assert np.mean(p_red < 12.0) <= 0.005, k  # a droop is a few samples: a rail's stroke and a fill at once
    assert 44.0 <= rep["supply_pressure_bar"]["min"] and rep["supply_pressure_bar"]["max"] <= 55.5
    for key in ("scenario", "bus", "duration_s", "frames", "rtf", "capacity_tracking_rms_nm"):
        assert key in rep
    assert json.loads((out / "report.json").read_text())["final_gear"] == "7"
    assert (out / "figure9_run.png").stat().st_size > 10000
    assert (out / "figure10_shift_34.png").stat().st_size > 10000


@pytest.mark.slow
def test_the_same_kpis_from_the_lockstep_bus_trace(upshift, tmp_path):
    """The arbitrated and the lockstep in-process bus stamp and order the frames differently within a step (the
    nodes see the same frames in both); the KPIs from either trace agree within that (a 10 ms frame's transmission
    time, < 1 ms), and `hil analyze` gives the run's verdict."""
    out, rep = upshift
    sync = run_in_virtual_time(RunSpec("upshift", tmp_path, plots=False, sync=True))
    assert sync["duration_s"] == rep["duration_s"] and len(sync["shifts"]) == len(rep["shifts"])
    for a, b in zip(sync["shifts"], rep["shifts"], strict=True):
        assert a.keys() == b.keys()
        for key, va in a.items():
            # tolerances: times one 10 ms truth sample (a 1 ms shift of a frame's stamp can move an edge across
            # one), speeds 1 ms of a slip closing at ~2000 rpm/s, slip energies that 10 ms of an open clutch's drag
            # (0.5 Nm at ~600 rpm of slip: 0.3 J), other figures 2 %
            tol = 0.011 if key.endswith("_s") else 2.0 if key.endswith("_rpm") else 0.0
            tol = 1.0 if key.startswith("slip_energy_j") else tol
            if isinstance(va, float):
                assert va == pytest.approx(b[key], rel=0.02, abs=tol), key
            else:
                assert va == b[key], key
    res = analyze(str(out / "trace.log"))
    assert res["verdict"] == {"scenario": "upshift", "passed": True, "failures": []}
    assert res["e2e_errors"] == 0 and res["timeouts"] == 0
    assert res["malformed"] == {}
    # 500 kbit/s: the ECUs' frames ~42 %, the HIL_* truth frames ~7 % more (a bench that must keep 50 % for its
    # ECUs alone puts the truth frames on a second channel)
    assert res["bus_load"]["peak"] <= 0.52


def test_trace_is_complete_and_deterministic(tmp_path):
    a = run_in_virtual_time(RunSpec("upshift", tmp_path / "a", plots=False, duration=3.0))
    b = run_in_virtual_time(RunSpec("upshift", tmp_path / "b", plots=False, duration=3.0))
    ta, tb = (tmp_path / "a" / "trace.log").read_bytes(), (tmp_path / "b" / "trace.log").read_bytes()
    assert ta == tb
    assert a["frames"] == b["frames"] == ta.count(b"\n")
    assert a["duration_s"] == pytest.approx(3.0, abs=0.002)  # times from the step counter, atol one step


@pytest.mark.slow
def test_nedc_first_ece_segment_follows_the_cycle(tmp_path):
    """First 100 s of the NEDC (two hills of the ECE, to 15 and 32 km/h): launches, up-shifts, the coast
    down-shifts of the second hill, stops; the report's cycle block. (Whether the 15 km/h hill shifts to 2nd
    at all is on the map's edge: the synchroniser rings' drag tipped it.)"""
    rep = run_in_virtual_time(RunSpec("nedc", tmp_path, plots=False, duration=100.0))
    cyc = rep["cycle"]
    assert cyc["name"] == "nedc"
    assert cyc["within_2kmh_fraction"] == 1.0  # the regulation band, everywhere
    assert cyc["max_error_kmh"] < 2.0
    assert abs(cyc["distance_km"] - cyc["cycle_distance_km"]) < 0.05
    assert all(s["completed"] and not s["findings"] for s in rep["shifts"]), rep["acceptance"]
    gears = {s["to_gear"] for s in rep["shifts"]}
    assert {"2", "1"} <= gears  # up- and down-shifts
    coast = [s for s in rep["shifts"] if s["to_gear"] < s["from_gear"]]
    assert coast and all(s["min_output_torque_ratio"] is None for s in coast)  # no drive torque: no ratio
    assert rep["acceptance"]["passed"] and rep["e2e_errors"] == 0 and rep["timeouts"] == 0


def test_engine_stalls_count_stops_with_the_ignition_on():
    """A stop after ignition off is a shut-down, not a stall."""
    from hil.analysis.kpi import engine_stalls

    t = np.arange(10.0)
    running = np.array([0, 1, 1, 0, 0, 1, 1, 1, 0, 0], dtype=float)  # stops at t = 3 and t = 8
    ignition = np.array([1, 1, 1, 1, 1, 1, 1, 0, 0, 0], dtype=float)  # off from t = 7
    dec = {"ECM_Engine": {"t": t, "EngineRunning": running}, "ECM_Driver": {"t": t, "Ignition": ignition}}
    assert engine_stalls(dec) == {"engine_stalls": 1}


@pytest.mark.slow
def test_plant_silence_at_speed_resumes_in_gear_without_a_relaunch():
    """The plant stalls for 40 ms in 4th at 84 km/h (its frames stop, as when its process is descheduled):
    the TCU times out, opens both clutches and asks the engine to hold its speed; once the frames are back it
    re-engages the gear the shift map holds (4th) instead of launching again in 1st (which would drag the
    engine far past its rev limit), and the up-shifts go on."""
    from hil.tools.bench import upshift_closed_loop

    k_silent = range(11_000, 11_040)
    gears, faults, n_max, n_fault_max = [], [], 0.0, 0.0
    with upshift_closed_loop() as (hub, plant, tcu):
        for k in range(15_500):
            hub.advance(k * 1_000_000)
            if k not in k_silent:
                plant.tick(k)
            tcu.tick(k)
            o = tcu.outputs
            if not gears or o["GearCurrent"] != gears[-1]:
                gears.append(o["GearCurrent"])
            faults.append(o["TcuFault"])
            n_e = plant.outputs["n_Engine"]
            n_max = max(n_max, n_e)
            if o["TcuFault"]:
                n_fault_max = max(n_fault_max, n_e)
                assert o["S_CCV1"] == o["S_CCV2"] == -1.0 and o["TrqIntervReq"] == 1.0
        assert tcu.stats.timeouts >= 1 and max(faults) == 1 and faults[-1] == 0
        assert plant.model.engine.running
    assert gears == [0, 1, 2, 3, 4, 0, 4, 5]  # 0: no clutch closed (start, and the fault)
    assert n_fault_max < 4000.0  # held near the 3300 rpm it had, no flare to the 6500 rpm limit
    assert n_max < 4600.0  # as in the run without the fault (4510 rpm at the 1-2 shift)


def test_resume_gear_follows_the_shift_map():
    from tcu_stub.tcu import Tcu

    tcu = Tcu()
    n_out = 84.0 / 3.6 / 0.32 * 60 / (2 * 3.14159)  # ~700 rpm at the wheels, about 84 km/h
    assert tcu._resume_gear("4", n_out, 0.5) == "4"  # 3240 rpm: inside the band, kept
    assert tcu._resume_gear("1", n_out, 0.5) == "4"  # walked up, never engaged 1st at speed
    assert tcu._resume_gear("7", n_out, 0.5) == "6"  # walked down to the first gear above the down-shift line
    assert tcu._resume_gear("3", 30.0, 0.0) is None  # crawling: launch again in 1st
    # limp home on the odd half with rail 1 (1st and 3rd) locked out: never the refused launch gear, which at
    # 45 km/h would drag the engine past its limit, but the lowest allowed gear under the up-shift line
    tcu.state.allowed, tcu.state.launch_gear = ("5", "7"), "1"
    n_45 = 45.0 / 3.6 / 0.32 * 60 / (2 * 3.14159)
    assert tcu._resume_gear("4", n_45, 0.5) == "5"


@pytest.mark.slow
def test_tcu_restarted_while_the_car_rolls_starts_from_the_plant_state():
    """The TCU dies mid 1-2 shift (the plant drains both clutches) and a new TCU comes up 3 s later at
    ~30 km/h: it takes the gear the shift map holds from what the plant reports, not a launch in 1st."""
    from hil.can.contract import TCU_ECUS, Contract
    from hil.runtime.node import Node
    from hil.tools.bench import upshift_closed_loop
    from tcu_stub.tcu import Tcu

    gears, n_after = [], []
    with upshift_closed_loop() as (hub, plant, tcu):
        node = tcu
        for k in range(9_500):
            hub.advance(k * 1_000_000)
            plant.tick(k)
            if k == 7_300:
                node = Node("tcu", Contract.load(), TCU_ECUS, Tcu(), tcu.bus, 1000)
                at_restart = dict(plant.outputs)
            if 4_300 <= k < 7_300:
                while tcu.bus.recv(0.0) is not None:  # a dead process reads nothing
                    pass
                continue
            node.tick(k)
            if k >= 7_300:
                if not gears or node.outputs["GearCurrent"] != gears[-1]:
                    gears.append(node.outputs["GearCurrent"])
                n_after.append(plant.outputs["n_Engine"])
    assert plant.stats.timeouts >= 1  # the plant saw its controller go
    # the gear the shift map holds at the speed and pedal the plant reported (all of its frames received first)
    held = Tcu()._resume_gear("1", at_restart["n_Output"], at_restart["AccelPedal"] / 100.0)
    assert 30.0 < at_restart["v_Vehicle"] < 31.0 and held == "2"
    assert gears[:2] == [0, 2]  # re-engaged in 2nd at 30.5 km/h, not a launch in 1st
    assert min(n_after[:500]) < 3500.0  # pulled down within 0.5 s from the 6500 rpm it flared to while no TCU ran


def test_a_shift_open_at_the_end_of_the_trace_is_a_failed_row(tmp_path):
    """Cut in the middle of the 1->2 shift (requested at 4.19 s): the row is there, not completed."""
    rep = run_in_virtual_time(RunSpec("upshift", tmp_path, plots=False, duration=4.4))
    last = rep["shifts"][-1]
    assert (last["from_gear"], last["to_gear"], last["completed"]) == ("1", "2", False)
    assert last["duration_s"] is None and "never" in last["failure"]
    assert not rep["acceptance"]["passed"]


@pytest.mark.parametrize(
    "scenario, params, seconds",
    [
        ("launch", "detailed", 6.0),
        ("kickdown", "detailed", 30.0),  # the kickdown at 25.2 s: power-on down-shifts
        ("hillstart", "detailed", 8.0),
        ("idle", "detailed", 3.0),
        ("wltc", "detailed", 30.0),
        ("upshift", "ideal", 7.0),
    ],
)
def test_every_scenario_and_the_ideal_clutch_run_clean(tmp_path, scenario, params, seconds):
    """Each scenario (shortened to its first seconds) and the ideal clutch: every requested shift completed
    from the plant's side, no claim the plant contradicts, no E2E error, timeout, NaN or engine stall."""
    rep = run_in_virtual_time(RunSpec(scenario, tmp_path, params=params, plots=False, duration=seconds))
    assert rep["duration_s"] == pytest.approx(seconds, abs=0.002)
    for s in rep["shifts"][:-1]:  # (the last may be cut by the shortened run)
        assert s["completed"] and s["findings"] == [], s
    assert rep["e2e_errors"] == 0 and rep["timeouts"] == 0 and rep["plant_nonfinite"] == 0 and rep["held_nan"] == 0
    assert rep.get("engine_stalls", 0) == 0
    assert max(rep["cylinder_pressure_bar"].values()) <= 17.0
