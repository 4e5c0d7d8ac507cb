"""The whole NEDC in virtual time (its own file: the longest test, so that the suite's workers share the rest)."""

import pytest

from hil.runtime.run_spec import RunSpec
from hil.runtime.session import run_in_virtual_time


def _decoded(out):
    from hil.can.contract import Contract
    from hil.traces.reader import decode_trace, read_candump

    return decode_trace(Contract.load(), read_candump(out / "trace.log"))


@pytest.mark.slow
@pytest.mark.long
def test_whole_nedc_stays_in_the_2kmh_band(tmp_path):
    """All 1180 s of the NEDC (four ECE segments and the EUDC up to 120 km/h) within +-2 km/h of the trace."""
    rep = run_in_virtual_time(RunSpec("nedc", tmp_path, plots=False))
    cyc = rep["cycle"]
    assert rep["duration_s"] == pytest.approx(1180.0)
    assert cyc["within_2kmh_fraction"] == 1.0, cyc
    assert abs(cyc["distance_km"] - cyc["cycle_distance_km"]) < 0.05
    assert rep["engine_stalls"] == 0
    assert rep["e2e_errors"] == 0 and rep["timeouts"] == 0
    status = _decoded(tmp_path)["TCU_Status"]
    assert not status["TcuFault"].any() and not status["TcuReaction"].any()  # 20 min without a false diagnosis


SHORT = ("hillstart", "idle", "cruise5", "coastdown")
ELSEWHERE = ("hillstarts",)  # tests/test_adaptation.py: its acceptance with the thermal protection on
UNDER_JITTER = (
    "upshift",
    "launch",
    "kickdown",
)  # tests/test_jitter.py: their acceptance for 20 seeds of a bench's timing


def test_every_shipped_scenario_is_covered_here():
    from plant.scenario import list_scenarios

    assert sorted((*SHORT, *UNDER_JITTER, *ELSEWHERE, "nedc", "wltc")) == list_scenarios()


@pytest.mark.slow
@pytest.mark.parametrize("scenario", SHORT)
def test_every_shipped_scenario_passes_its_acceptance_with_the_stub(tmp_path, scenario):
    """Its own [acceptance], every safety criterion, no finding, cancelled shifts returning cleanly."""
    rep = run_in_virtual_time(RunSpec(scenario, tmp_path, plots=False))
    assert rep["acceptance"]["passed"], rep["acceptance"]["failures"]
    assert all(c["ok"] for c in rep["safety"].values())


@pytest.mark.slow
@pytest.mark.long
@pytest.mark.parametrize("cycle", ("nedc", "wltc"))
def test_the_drive_cycles_pass_their_acceptance_with_the_stub(tmp_path, cycle):
    rep = run_in_virtual_time(RunSpec(cycle, tmp_path, plots=False))
    assert rep["acceptance"]["passed"], rep["acceptance"]["failures"]
    assert rep["cycle"]["within_2kmh_fraction"] == 1.0
