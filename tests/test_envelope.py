"""Issue 13's acceptance: the up-shift holds at every corner of the plant's variation, the TCU stub learning
from a deliberately nominal calibration (`hil envelope`; it sees only the bus, the judge only the plant)."""

from __future__ import annotations

import pytest

from hil.tools.envelope import CORNERS, markdown, run_envelope

pytestmark = pytest.mark.xdist_group("test_envelope")  # its module fixture runs once: keep its tests on one worker

MU_NOMINAL = 0.30  # the plant's friction table around its mid slip (plant/params/detailed.toml)


@pytest.fixture(scope="module")
def envelope(tmp_path_factory):
    out = tmp_path_factory.mktemp("envelope")
    return {r["corner"]: r for r in run_envelope(out, workers=1)}, out


@pytest.mark.slow
def test_every_corner_passes_after_at_most_three_adaptation_shifts(envelope):
    rows, out = envelope
    assert set(rows) == set(CORNERS)
    for name, r in rows.items():
        assert r["adapted_run"]["acceptance"]["passed"], (name, r["adapted_run"]["acceptance"])
        assert r["learning_run"]["passed_after_adaptation_shifts"], (name, r["learning_run"]["acceptance"])
        # a corner of the variation is no fault: the stub's diagnosis must not call one (tcu_stub/diagnosis.py)
        assert r["learning_run"]["diagnosis"] is None and r["adapted_run"]["diagnosis"] is None, name
    table = (out / "envelope.md").read_text()
    assert table == markdown(list(rows.values())) and table.count("| passed |") == len(CORNERS)


@pytest.mark.slow
def test_the_cold_corners_degrade_as_a_real_tcu_does(envelope):
    """At -30 degC every up-shift completes in under 1.5 s with a torque ratio above 0.2 and no false claim; at
    -40 degC every safety criterion passes and the car drives off (the ECU's torque error on in both)."""
    rows, _ = envelope
    cold = rows["oil -30 degC"]["adapted_run"]
    assert len(cold["shifts"]) == 6
    for s in cold["shifts"]:
        assert s["completed"] and s["duration_s"] < 1.5 and s["min_output_torque_ratio"] > 0.2 and not s["findings"]
    colder = rows["oil -40 degC"]["adapted_run"]
    assert colder["safety_passed"] and colder["drivable_kmh"] > 10.0
    # slower when cold: the fills of -40 degC against the nominal corner's
    assert colder["first_shift"]["prefill_s"] > rows["nominal"]["adapted_run"]["first_shift"]["prefill_s"]


@pytest.mark.slow
def test_the_stub_learns_the_touch_point_and_the_friction_it_was_not_told(envelope):
    """Learnt from p_Cyl, s_C, speeds and engine torque on the bus: the touch-point offsets within 0.05 mm of the
    plant's (which also moves with the plates' temperature), friction relative to the nominal corner within 7 %."""
    rows, _ = envelope
    for name, offset_mm in (("touch point -0.3 mm", -0.3), ("touch point +0.5 mm", 0.5), ("worn lining (0.4 mm)", 0.4)):
        for k in ("K1", "K2"):
            assert rows[name]["learnt"][k]["touch_offset_m"] * 1e3 == pytest.approx(offset_mm, abs=0.05), (name, k)
            assert rows[name]["learnt"][k]["kiss_updates"] >= 3, (name, k)  # learnt from fills, not set
    for k in ("K1", "K2"):
        nominal = rows["nominal"]["learnt"][k]["friction_factor"]
        assert rows["nominal"]["learnt"][k]["touch_offset_m"] == pytest.approx(0.0, abs=0.05e-3)
        for name, mu in (("mu 0.25", 0.25), ("mu 0.40", 0.40)):
            learnt = rows[name]["learnt"][k]["friction_factor"] / nominal
            assert learnt == pytest.approx(mu / MU_NOMINAL, rel=0.07), (name, k)
