"""The main job: the paper's up-shift run in virtual time, its report, and `hil analyze` on its trace."""

import json

import numpy as np
import pytest

from hil.analyze import analyze
from hil.session import run_in_virtual_time


@pytest.fixture(scope="module")
def upshift(tmp_path_factory):
    out = tmp_path_factory.mktemp("upshift")
    report = run_in_virtual_time("upshift", out, plots=True)
    return out, report


@pytest.mark.slow
def test_upshift_run_reaches_seventh_with_good_shifts(upshift):
    out, rep = upshift
    shifts = [s for s in rep["shifts"] if s["completed"]]
    assert [(s["from_gear"], s["to_gear"]) for s in shifts] == [(str(g), str(g + 1)) for g in range(1, 7)]
    assert rep["final_gear"] == "7"
    for s in shifts:
        assert s["duration_s"] < 1.0 and s["prefill_s"] < 0.3
        assert s["min_output_torque_ratio"] > 0.2
    assert rep["e2e_errors"] == 0 and rep["timeouts"] == 0 and rep["overruns"] == 0
    assert rep["engine_stalls"] == 0
    assert max(rep["cylinder_pressure_bar"].values()) <= 16.0 + 1.0
    assert 44.0 <= rep["supply_pressure_bar"]["min"] and rep["supply_pressure_bar"]["max"] <= 55.5
    for key in ("scenario", "bus", "duration_s", "frames", "rtf", "capacity_tracking_rms_nm"):
        assert key in rep
    assert json.loads((out / "report.json").read_text())["final_gear"] == "7"
    assert (out / "figure9_run.png").stat().st_size > 10000
    assert (out / "figure10_shift_34.png").stat().st_size > 10000


@pytest.mark.slow
def test_analyze_on_the_run_trace_gives_the_same_shift_kpis(upshift):
    out, rep = upshift
    res = analyze(str(out / "trace.log"))
    assert res["shifts"] == rep["shifts"]
    assert res["e2e_errors"] == 0 and res["timeouts"] == 0
    assert res["malformed"] == {}
    assert res["bus_load"]["peak"] <= 0.5


def test_trace_is_complete_and_deterministic(tmp_path):
    a = run_in_virtual_time("upshift", tmp_path / "a", plots=False, duration=3.0)
    b = run_in_virtual_time("upshift", tmp_path / "b", plots=False, duration=3.0)
    ta, tb = (tmp_path / "a" / "trace.log").read_bytes(), (tmp_path / "b" / "trace.log").read_bytes()
    assert ta == tb
    assert a["frames"] == b["frames"] == ta.count(b"\n")
    assert a["duration_s"] == pytest.approx(3.0, abs=0.002)  # times from the step counter, atol one step


@pytest.mark.slow
def test_nedc_first_ece_segment_follows_the_cycle(tmp_path):
    """First 60 s of the NEDC: launch, up-shifts, down-shifts, stop; the report's cycle block."""
    rep = run_in_virtual_time("nedc", tmp_path, plots=False, duration=60.0)
    cyc = rep["cycle"]
    assert cyc["name"] == "nedc"
    assert cyc["within_2kmh_fraction"] == 1.0  # the regulation band, everywhere
    assert cyc["max_error_kmh"] < 2.0
    assert abs(cyc["distance_km"] - cyc["cycle_distance_km"]) < 0.05
    gears = {s["to_gear"] for s in rep["shifts"] if s["completed"]}
    assert {"2", "1"} <= gears  # up- and down-shifts
    assert rep["e2e_errors"] == 0 and rep["timeouts"] == 0


@pytest.mark.slow
def test_whole_nedc_stays_in_the_2kmh_band(tmp_path):
    """All 1180 s of the NEDC (four ECE segments and the EUDC up to 120 km/h) within +-2 km/h of the trace."""
    rep = run_in_virtual_time("nedc", tmp_path, plots=False)
    cyc = rep["cycle"]
    assert rep["duration_s"] == pytest.approx(1180.0)
    assert cyc["within_2kmh_fraction"] == 1.0, cyc
    assert abs(cyc["distance_km"] - cyc["cycle_distance_km"]) < 0.05
    assert rep["engine_stalls"] == 0
    assert rep["e2e_errors"] == 0 and rep["timeouts"] == 0


def test_engine_stalls_count_stops_with_the_ignition_on():
    """A stop after ignition off is a shut-down, not a stall."""
    from hil.kpi import engine_stalls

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
    from hil.bench import upshift_closed_loop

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


@pytest.mark.slow
def test_tcu_restarted_while_the_car_rolls_starts_from_the_plant_state():
    """The TCU dies mid 1-2 shift (the plant drains both clutches) and a new TCU comes up 3 s later at
    ~30 km/h: it takes the gear the shift map holds from what the plant reports, not a launch in 1st."""
    from hil.bench import upshift_closed_loop
    from hil.contract import TCU_ECUS, Contract
    from hil.node import Node
    from tcu_stub.tcu import Tcu

    gears, n_after = [], []
    with upshift_closed_loop() as (hub, plant, tcu):
        node = tcu
        for k in range(9_500):
            hub.advance(k * 1_000_000)
            plant.tick(k)
            if k == 7_300:
                node = Node("tcu", Contract.load(), TCU_ECUS, Tcu(), tcu.bus, 1000)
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
    assert gears == [0, 3]  # re-engaged in 3rd at 31 km/h
    assert max(n_after[1000:]) < 3500.0  # pulled down from the 6500 rpm it flared to while no TCU ran
