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
