"""The judge: shift KPIs and acceptance from the plant's side, never from the controller's word.

Firmware doubles replace the TCU stub in the closed loop (virtual time, deterministic): one that claims FINISH
without synchronising, one that never fills the on-coming clutch. Each must fail `hil run`'s acceptance and
`hil analyze`'s verdict, while the stub passes.
"""

from __future__ import annotations

from collections.abc import Mapping

import pytest

from hil.analysis.acceptance import acceptance
from hil.analysis.analyze import analyze
from hil.analysis.shifts import FINISH, INERTIA, PREFILL, TORQUE, driving_gear_now
from hil.runtime.run_spec import RunSpec
from hil.runtime.session import run_in_virtual_time
from tcu_stub.tcu import Tcu

pytestmark = pytest.mark.xdist_group("test_judge")  # its module fixture runs once: keep its tests on one worker

TWO_SHIFTS_S = 7.0  # launch, 1->2 (requested at 4.2 s) and 2->3 (5.7 s), each done within 0.5 s


class FirmwareDouble:
    """A TCU whose outputs are changed after the stub computed them (composition: the stub may be compiled)."""

    def __init__(self, mutate) -> None:
        self.inner = Tcu(h=0.001)
        self.mutate = mutate

    def step(self, t: float, inputs: Mapping[str, float], stale: frozenset[str]) -> Mapping[str, float]:
        out = dict(self.inner.step(t, inputs, stale))
        self.mutate(out)
        return out


def claims_finish_early(out: dict) -> None:
    """Reports FINISH and the new gear as soon as the torque phase begins: no synchronisation seen."""
    if out["ShiftPhase"] in (TORQUE, INERTIA):
        out["ShiftPhase"] = FINISH
        out["GearCurrent"] = out["GearTarget"]


def never_fills(out: dict) -> None:
    """Keeps the on-coming clutch's valve draining during a shift; its own timers still run the phases."""
    if PREFILL <= out["ShiftPhase"] <= FINISH:
        on = 1 if int(out["GearTarget"]) % 2 else 2
        out[f"S_CCV{on}"] = -1.0


@pytest.fixture(scope="module")
def stub_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("stub")
    return out, run_in_virtual_time(RunSpec("upshift", out, plots=False, duration=TWO_SHIFTS_S))


def _two_shift_criteria() -> dict:
    return {"shifts": ["1-2", "2-3"], "max_shift_s": 1.0, "max_prefill_s": 0.3, "min_torque_ratio": 0.2}


def test_the_stub_passes_from_the_plants_side(stub_run):
    out, rep = stub_run
    assert [(s["from_gear"], s["to_gear"], s["completed"]) for s in rep["shifts"]] == [
        ("1", "2", True),
        ("2", "3", True),
    ]
    for s in rep["shifts"]:
        assert s["findings"] == []
        assert 0.3 < s["duration_s"] < 1.0 and 0.05 < s["prefill_s"] < 0.3
        assert s["torque_phase_s"] > 0.05 and s["inertia_phase_s"] > 0.05
        # plant-side phases add up to the shift: pre-fill starts at the request here (the gear was preselected)
        total = s["prefill_s"] + s["torque_phase_s"] + s["inertia_phase_s"]
        assert total == pytest.approx(s["duration_s"], abs=0.03)  # 3 samples of 10 ms frames
        assert s["slip_at_claimed_finish_rpm"] <= 20.0  # the stub claims FINISH only once synchronised
        # the gear step is not a hole: against the old-to-new line, the drop during the shift is the hole alone
        assert 0.5 < s["min_output_torque_ratio"] < 1.0
        assert s["peak_jerk_mps3"] < 45.0  # the driveline shuffles since it has compliance (1->2: 36 m/s^3)
    assert acceptance(rep, _two_shift_criteria()) == {"passed": True, "failures": []}
    assert analyze(str(out / "trace.log"), scenario="none")["verdict"]["passed"]


def test_a_tcu_that_claims_finish_without_synchronising_fails(tmp_path, stub_run):
    rep = run_in_virtual_time(
        RunSpec("upshift", tmp_path, plots=False, duration=TWO_SHIFTS_S),
        tcu_factory=lambda: FirmwareDouble(claims_finish_early),
    )
    s12 = rep["shifts"][0]
    assert s12["completed"]  # the stub underneath still shifts: the plant completes it ...
    assert any("claimed FINISH with" in f for f in s12["findings"])  # ... but the claim came with slip
    assert s12["slip_at_claimed_finish_rpm"] > 100
    assert s12["duration_s"] == pytest.approx(stub_run[1]["shifts"][0]["duration_s"], abs=0.011)  # plant's timing
    acc = acceptance(rep, _two_shift_criteria())
    assert not acc["passed"] and any("the controller claimed FINISH" in f for f in acc["failures"])
    verdict = analyze(str(tmp_path / "trace.log"), scenario="none")["verdict"]
    assert not verdict["passed"]


def test_a_tcu_that_never_fills_fails(tmp_path):
    rep = run_in_virtual_time(
        RunSpec("upshift", tmp_path, plots=False, duration=TWO_SHIFTS_S),
        tcu_factory=lambda: FirmwareDouble(never_fills),
    )
    s12 = rep["shifts"][0]
    assert not s12["completed"] and s12["duration_s"] is None and s12["prefill_s"] is None
    assert "touch point" in s12["failure"] and "never synchronised" in s12["failure"]
    assert rep["final_gear"] != "2"  # the plant never drove in 2nd, whatever the controller says
    acc = acceptance(rep, _two_shift_criteria())
    assert not acc["passed"] and any("not completed" in f for f in acc["failures"])
    assert not analyze(str(tmp_path / "trace.log"), scenario="none")["verdict"]["passed"]


def test_acceptance_criteria_each_can_fail(stub_run):
    _, rep = stub_run
    assert not acceptance(rep, {"max_shift_s": 0.3})["passed"]
    assert not acceptance(rep, {"max_prefill_s": 0.05})["passed"]
    assert not acceptance(rep, {"min_torque_ratio": 0.99})["passed"]
    assert not acceptance(rep, {"max_jerk_mps3": 0.1})["passed"]
    assert not acceptance(rep, {"shifts": ["1-2"]})["passed"]
    assert not acceptance(rep, {"final_gear": 7})["passed"]
    assert not acceptance({**rep, "timeouts": 1}, {})["passed"]
    assert not acceptance({**rep, "plant_nonfinite": 3}, {})["passed"]
    assert not acceptance({**rep, "run_failures": ["the plant process wrote no statistics"]}, {})["passed"]


def test_driving_gear_needs_engaged_gear_closed_clutch_and_synchronised_engine():
    base = {"GearEngaged1": 3, "GearEngaged2": 4, "T_C1_Cap": 200.0, "T_C2_Cap": 0.0}
    assert driving_gear_now({**base, "n_Engine": 3000.0, "n_Shaft1": 3005.0, "n_Shaft2": 2200.0}) == 3
    assert driving_gear_now({**base, "n_Engine": 3000.0, "n_Shaft1": 2900.0, "n_Shaft2": 2200.0}) == 0  # slipping
    assert driving_gear_now({**base, "T_C1_Cap": 1.0, "n_Engine": 3000.0, "n_Shaft1": 3000.0}) == 0  # open
    assert driving_gear_now({**base, "GearEngaged1": 0, "n_Engine": 3000.0, "n_Shaft1": 3000.0}) == 0  # neutral


def test_upshift_scenario_stops_on_the_plants_seventh_gear(tmp_path):
    """The run ends 3 s after the plant drives in 7th (RunEnd), not when the controller says so."""
    rep = run_in_virtual_time(
        RunSpec("upshift", tmp_path, plots=False),
        tcu_factory=lambda: FirmwareDouble(lambda out: out.update(GearCurrent=7)),
    )
    assert rep["final_gear"] == "7" and rep["final_gear_claimed"] == "7"
    assert rep["duration_s"] == pytest.approx(rep["shifts"][-1]["t_request_s"] + 0.36 + 3.0, abs=0.1)
