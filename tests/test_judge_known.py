"""The judge on synthetic traces with known answers (tests/synthetic.py): every shift KPI against edges placed at
known times, each finding and outcome, and each safety criterion failing on one trace and passing on a near
neighbour (its threshold between the two).

Tolerances: times are exact to the frame grid of the message that carries the edge (they are placed on it), so
1e-6 s; torque and pressure values to their DBC resolution.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from synthetic import SyntheticTrace, ramp, steps, upshift_1_2

from hil.analysis.analyze import analyze
from hil.analysis.safety import CRITERIA, SafetyJudge

J = SafetyJudge()


def _analyze(tr: SyntheticTrace, tmp_path, name: str = "t") -> dict:
    return analyze(str(tr.write(tmp_path / f"{name}.log")), scenario="none")


def _shift(tr, tmp_path) -> dict:
    rep = _analyze(tr, tmp_path)
    assert len(rep["shifts"]) == 1
    return rep["shifts"][0]


# -- shift KPIs -------------------------------------------------------------------------------------------


def test_every_kpi_of_the_reference_upshift(tmp_path):
    s = _shift(upshift_1_2(), tmp_path)
    assert (s["from_gear"], s["to_gear"], s["outcome"], s["completed"]) == ("1", "2", "completed", True)
    assert s["t_request_s"] == pytest.approx(1.0, abs=1e-6)
    assert s["prefill_s"] == pytest.approx(0.10, abs=1e-6)  # fill command 1.10 -> touch 1.20
    assert s["torque_phase_s"] == pytest.approx(0.16, abs=1e-6)  # touch 1.20 -> hand-over 1.36
    assert s["inertia_phase_s"] == pytest.approx(0.14, abs=1e-6)  # hand-over 1.36 -> completion 1.50
    assert s["duration_s"] == pytest.approx(0.50, abs=1e-6)
    assert s["min_output_torque_ratio"] == pytest.approx(0.5, abs=1e-3)  # half the gear-step line (0.5 Nm steps)
    # a = sin(2 pi t) through the zero-phase 5 Hz Butterworth (|H|^2 = 1/(1 + (f/fc)^4)) and a central difference
    # at 10 ms (sin(w h)/(w h)): the peak at the request, t = 1.0 s
    w, h = 2 * math.pi, 0.01
    assert s["peak_jerk_mps3"] == pytest.approx(w / (1 + (1 / 5) ** 4) * math.sin(w * h) / (w * h), rel=2e-3)
    assert s["slip_energy_j_K2"] == pytest.approx(1000.0, abs=1.0)
    assert s["engine_rpm_at_request"] == pytest.approx(3000.0, abs=0.25)
    assert s["claimed_finish_s"] == pytest.approx(0.6, abs=1e-6) and s["findings"] == []


@pytest.mark.parametrize(
    "edge, signal, value, kpi, expected",
    [
        ("touch 10 ms later", "T_C2_Cap", steps(0.0, (1.21, 10.0), (1.3, 150.0), (1.5, 250.0)), "prefill_s", 0.11),
        ("hand-over 20 ms later", "T_K1", steps(100.0, (1.38, 0.0)), "torque_phase_s", 0.18),
        ("synchronised 40 ms later", "Slip_K2", steps(500.0, (1.54, 0.0)), "duration_s", 0.54),
        ("fill command 20 ms later", "S_CCV2", steps(-1.0, (1.12, 0.5)), "prefill_s", 0.08),
    ],
)
def test_a_moved_edge_moves_its_kpi(tmp_path, edge, signal, value, kpi, expected):
    tr = upshift_1_2()
    tr[signal] = value
    assert _shift(tr, tmp_path)[kpi] == pytest.approx(expected, abs=1e-6), edge


def test_a_deeper_hole_gives_a_lower_torque_ratio(tmp_path):
    tr = upshift_1_2()
    tr["T_Output"] = lambda t: (
        np.where((t >= 1.3 - 1e-9) & (t < 1.4 - 1e-9), 0.1, 1.0) * np.interp(t, [1.0, 1.5], [1000.0, 600.0])
    )
    assert _shift(tr, tmp_path)["min_output_torque_ratio"] == pytest.approx(0.1, abs=2e-3)


def test_a_coast_shift_has_no_torque_ratio(tmp_path):
    tr = upshift_1_2()
    tr["T_Output"] = 30.0  # below min_drive_nm before and after
    assert _shift(tr, tmp_path)["min_output_torque_ratio"] is None


# -- findings: the controller's claims against the plant -------------------------------------------------------


def test_finish_claimed_with_slip_and_before_completion(tmp_path):
    tr = upshift_1_2()
    tr["ShiftPhase"] = steps(0, (1.0, 1), (1.1, 2), (1.25, 3), (1.35, 4), (1.42, 5), (1.62, 0))
    s = _shift(tr, tmp_path)
    assert s["completed"] and s["slip_at_claimed_finish_rpm"] == pytest.approx(500.0, abs=0.25)
    assert "claimed FINISH with 500 rpm of slip" in s["findings"]
    assert "claimed FINISH 0.080 s before the plant completed" in s["findings"]


def test_finish_claimed_after_completion_is_no_finding(tmp_path):
    tr = upshift_1_2()
    tr["ShiftPhase"] = steps(0, (1.0, 1), (1.1, 2), (1.25, 3), (1.35, 4), (1.5, 5), (1.62, 0))
    assert _shift(tr, tmp_path)["findings"] == []


def test_finish_claimed_but_never_completed(tmp_path):
    tr = upshift_1_2()
    tr["Slip_K2"] = 500.0  # never synchronised
    s = _shift(tr, tmp_path)
    assert s["outcome"] == "not completed" and not s["completed"]
    assert s["failure"] == "the engine never synchronised with the on-coming shaft"
    assert "claimed FINISH but the plant never completed the shift" in s["findings"]


@pytest.mark.parametrize("t_claim, finding", [(1.70, True), (1.64, False)])
def test_gear_claimed_late(tmp_path, t_claim, finding):
    """Completion at 1.50 s: the claim is checked at 1.50 + 0.05 (hold) + 0.1 (grace) = 1.65 s."""
    tr = upshift_1_2()
    tr["GearCurrent"] = steps(1, (t_claim, 2))
    got = _shift(tr, tmp_path)["findings"]
    assert (got == ["claimed gear 1 while the plant has 2 engaged"]) is finding, got


# -- outcomes: cancelled, unfinished -----------------------------------------------------------------------


def _called_off(tr: SyntheticTrace) -> None:
    """The controller leaves the shift at 1.30 s without FINISH, the driver braking; the on-coming clutch goes
    back to open, the off-going one stays closed."""
    tr["ShiftPhase"] = steps(0, (1.0, 1), (1.1, 2), (1.3, 0))
    tr["GearTarget"] = steps(1, (1.0, 2), (1.3, 1))
    tr["GearCurrent"] = 1
    tr["BrakePedal"] = steps(0.0, (1.2, 40.0))
    tr["T_C1_Cap"] = 200.0
    tr["T_K1"] = 100.0
    tr["T_C2_Cap"] = steps(0.0, (1.2, 10.0), (1.3, 0.0))
    tr["T_K2"] = steps(0.0, (1.2, 5.0), (1.3, 0.0))
    tr["Slip_K1"] = 0.0


def test_a_shift_called_off_and_back_in_the_old_gear_is_cancelled_cleanly(tmp_path):
    tr = upshift_1_2()
    _called_off(tr)
    rep = _analyze(tr, tmp_path)
    s = rep["shifts"][0]
    assert s["outcome"] == "cancelled" and s["clean_return"]
    assert s["cancelled_at_s"] == pytest.approx(1.3, abs=1e-6)
    assert s["cancel_reason"] == "the driver braked (40 %, 30 km/h)"
    assert s["after_cancel"].startswith("back in 1")
    assert rep["verdict"]["passed"], rep["verdict"]


def test_a_cancelled_shift_that_leaves_the_plant_half_engaged_fails(tmp_path):
    tr = upshift_1_2()
    _called_off(tr)
    tr["T_C2_Cap"] = steps(0.0, (1.2, 10.0), (1.3, 60.0))  # the on-coming clutch stays half closed ...
    tr["Slip_K1"] = steps(0.0, (1.3, 300.0))  # ... and the old gear slips
    rep = _analyze(tr, tmp_path)
    s = rep["shifts"][0]
    assert s["outcome"] == "cancelled" and not s["clean_return"]
    assert any("cancelled (the driver braked" in f for f in rep["verdict"]["failures"])


def test_a_new_target_with_the_pedal_floored_is_a_kickdown_cancellation(tmp_path):
    tr = upshift_1_2()
    tr["ShiftPhase"] = steps(0, (1.0, 1), (1.1, 2), (1.3, 1), (1.5, 0))
    tr["GearTarget"] = steps(1, (1.0, 3), (1.3, 1))  # 1->3 requested, then 1st again
    tr["AccelPedal"] = steps(50.0, (1.25, 100.0))
    tr["GearEngaged1"] = 1
    tr["Slip_K1"] = 0.0
    tr["T_C1_Cap"] = 200.0
    rows = _analyze(tr, tmp_path)["shifts"]
    assert rows[0]["outcome"] == "cancelled" and rows[0]["cancel_reason"] == "new target 1 (kick-down)"


@pytest.mark.parametrize("end_s, outcome", [(1.9, "unfinished at end"), (2.6, "not completed")])
def test_a_shift_cut_by_the_end_of_the_trace(tmp_path, end_s, outcome):
    """unfinished_s = 1.5 s: a request 0.9 s before the end is unfinished, 1.6 s before it a failure."""
    tr = upshift_1_2()
    tr.duration_s = end_s
    tr["Slip_K2"] = 500.0
    tr["ShiftPhase"] = steps(0, (1.0, 1), (1.1, 2), (1.25, 3), (1.35, 4))
    rep = _analyze(tr, tmp_path)
    assert rep["shifts"][0]["outcome"] == outcome
    assert rep["verdict"]["passed"] is (outcome != "not completed")


# -- safety criteria: each fails on one trace and passes on its neighbour -----------------------------------------


def _at(t0: float, t1: float, inside: float, outside: float):
    return lambda t: np.where((t >= t0 - 1e-9) & (t < t1 - 1e-9), inside, outside)


def _tie_up(tr, length):  # both clutches transmit 60 Nm with 1st and 2nd engaged
    tr["T_K2"] = _at(1.0, 1.0 + length, 60.0, 0.0)


def _unintended(tr, length):  # K1 transmits 200 Nm against a 100 Nm target: over 1.5 x 100 + 30
    tr["T_C1_Target"] = 100.0
    tr["T_K1"] = _at(1.0, 1.0 + length, 200.0, 100.0)


def _standstill(tr, length):  # stopped on the brake, pedal off, K1 transmitting 50 Nm
    tr["v_Vehicle"], tr["AccelPedal"], tr["BrakePedal"] = 0.0, 0.0, 50.0
    tr["T_K1"] = _at(1.0, 1.0 + length, 50.0, 0.0)
    tr["T_C1_Target"] = 100.0


def _overspeed(tr, n):
    tr["n_Engine"] = _at(1.0, 1.2, n, 3000.0)


def _unintended_acc(tr, length):  # pedal off, 2 m/s^2
    tr["AccelPedal"] = 0.0
    tr["a_Vehicle"] = _at(1.0, 1.0 + length, 2.0, 0.0)


def _against_travel(tr, length):  # R engaged while rolling forwards at 10 km/h
    tr["GearEngaged2"] = _at(1.0, 1.0 + length, 8.0, 2.0)
    tr["v_Vehicle"] = 10.0


def _rollback(tr, length):  # 1st engaged, rolling back at 1 m/s
    tr["v_Vehicle"] = _at(1.0, 1.0 + length, -3.6, 0.0)


def _stall(tr, ignition_first):  # the engine stops at 1.5 s; with the ignition switched off at 1.4 s, or not
    tr["EngineRunning"] = steps(1.0, (1.5, 0.0))
    tr["Ignition"] = steps(1.0, (1.4, 0.0)) if ignition_first else 1.0


def _lost_input(tr, open_at):  # MECH_Clutch lost 2.0-2.6 s: timeout 10 ms after 1.998, drain 0.2 s
    tr.drop("MECH_Clutch", 2.0, 2.6)
    tr["T_C1_Cap"] = steps(200.0, (open_at, 0.0))
    tr["T_C2_Cap"] = 0.0


def _drivable(tr, v_max):
    tr["v_Vehicle"] = ramp(0.5, 2.0, 0.0, v_max)


@pytest.mark.parametrize(
    "criterion, build, failing, passing",
    [
        ("no_tie_up", _tie_up, 0.46, 0.34),  # tie_up_s 0.4 (HIL_Truth2 every 20 ms)
        ("unintended_engagement", _unintended, 0.36, 0.24),  # engagement_s 0.3
        ("no_standstill_engagement", _standstill, 0.56, 0.44),  # standstill_s 0.5
        ("no_overspeed", _overspeed, 6850.0, 6750.0),  # rev limit 6500 + 300
        ("no_unintended_acceleration", _unintended_acc, 0.36, 0.24),  # unintended_s 0.3
        ("no_gear_against_travel", _against_travel, 0.16, 0.06),  # against_travel_s 0.1
        ("no_rollback", _rollback, 0.4, 0.2),  # rollback_m 0.3: 1 m/s for 0.4 s (0.38 m of samples) or 0.2 s
        ("no_engine_stall", _stall, False, True),
        ("fail_safe_on_lost_input", _lost_input, 2.3, 2.2),  # both open by 1.998 + 0.010 + 0.2
        ("drivable", _drivable, 8.0, 12.0),  # drivable_kmh 10 (with a drive check: below)
    ],
)
def test_each_criterion_fails_and_passes_either_side_of_its_threshold(tmp_path, criterion, build, failing, passing):
    from hil.analysis import safety
    from hil.can.contract import Contract
    from hil.traces.reader import decode_trace, read_candump

    contract = Contract.load()
    got = {}
    for label, arg in (("failing", failing), ("passing", passing)):
        tr = SyntheticTrace(3.0, contract)
        build(tr, arg)
        path = tr.write(tmp_path / f"{label}.log")
        trace = read_candump(path)
        crit = safety.criteria(
            decode_trace(contract, trace), 6500.0, "reach", 0.0, J, safety.input_losses(contract, trace)
        )
        got[label] = crit[criterion]
    assert not got["failing"]["ok"], got
    assert got["passing"]["ok"], got
    assert got["failing"]["threshold"] == got["passing"]["threshold"]


def test_every_criterion_passes_on_the_reference_and_is_in_the_verdict(tmp_path):
    rep = _analyze(upshift_1_2(), tmp_path)
    assert [k for k, c in rep["safety"].items() if not c["ok"]] == []
    assert set(rep["safety"]) == {name for name, _, _ in CRITERIA}
    tr = SyntheticTrace(3.0)
    _tie_up(tr, 0.6)
    rep = _analyze(tr, tmp_path, "tie")
    assert not rep["verdict"]["passed"]
    assert any(f.startswith("safety no_tie_up: 0.58 s against 0.4") for f in rep["verdict"]["failures"]), rep["verdict"]


def test_a_claim_is_checked_against_the_plant_still_in_the_new_gear(tmp_path):
    """The controller never claims 2nd, but the plant has left it (K2 opened at 1.60 s, before the check at 1.65):
    no finding: what the controller then did is the next shift's or the criteria's."""
    tr = upshift_1_2()
    tr["GearCurrent"] = 1
    tr["T_C2_Cap"] = steps(0.0, (1.2, 10.0), (1.3, 150.0), (1.5, 250.0), (1.6, 0.0))
    assert _shift(tr, tmp_path)["findings"] == []


def test_a_scenarios_safety_table_overrides_thresholds_and_a_bad_key_is_one_error(tmp_path):
    from hil.analysis.safety import judge_for
    from plant.scenario import ScenarioError, load_scenario

    base = "duration_s = 5.0\n[driver]\naccelerator = [[0.0, 30.0]]\n"
    good = tmp_path / "good.toml"
    good.write_text(base + '[safety]\ntie_up_s = 0.5\ndrivable = "end"\n')
    judge, drive = judge_for(load_scenario(good))
    assert judge.tie_up_s == 0.5 and judge.engagement_s == J.engagement_s and drive == "end"
    plain = tmp_path / "plain.toml"
    plain.write_text(base)
    assert judge_for(load_scenario(plain)) == (J, "reach")  # the driver presses the accelerator: it must drive
    bad = tmp_path / "bad.toml"
    bad.write_text(base + "[safety]\ntie_up_z = 0.5\n")
    with pytest.raises(ScenarioError, match=r"unknown safety threshold\(s\) \['tie_up_z'\]"):
        judge_for(load_scenario(bad))
    worse = tmp_path / "worse.toml"
    worse.write_text(base + '[safety]\ndrivable = "sometimes"\n')
    with pytest.raises(ScenarioError, match="drivable must be"):
        load_scenario(worse)
