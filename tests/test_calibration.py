"""The TCU stub's calibration: typed sections checked against their schema at start-up (one line per problem),
`--tcu-set` on top, the gearbox layout from it, and the drive modes the stub goes through."""

from __future__ import annotations

import copy
import subprocess
import sys
from collections.abc import Mapping

import pytest

from tcu_stub.cal_schema import SCHEMA
from tcu_stub.calibration import CalibrationError, calibration, load_calibration, load_tcu_params, problems
from tcu_stub.drive_state import DriveMode
from tcu_stub.rails import GearLayout
from tcu_stub.tcu import Tcu

RAW = load_tcu_params()


def test_the_shipped_calibration_fits_its_schema_key_for_key():
    assert problems(RAW) == []
    keys = {f"{s}.{k}" for s, sec in RAW.items() for k in sec}
    assert keys == set(SCHEMA)
    for key, spec in SCHEMA.items():
        assert spec.unit and spec.tag in "QCES" and spec.source, key


def _broken(**changes) -> dict:
    raw = copy.deepcopy(RAW)
    for key, value in changes.items():
        section, name = key.split("__")
        if value is None:
            del raw[section][name]
        else:
            raw[section][name] = value
    return raw


@pytest.mark.parametrize(
    "changes, expected",
    [
        ({"shift__sync_rpm": -5.0}, "shift.sync_rpm = -5.0: outside 0 .. 8000 rpm"),
        ({"launch__lock_rpm": "fast"}, "launch.lock_rpm = 'fast': expected a number"),
        ({"launch__lock_rpm": None}, "launch.lock_rpm: missing"),
        ({"launch__lock_rmp": 60.0}, "launch.lock_rmp: unknown key"),
        ({"adaptation__enabled": 1}, "adaptation.enabled = 1: expected true or false"),
        (
            {"prefill__fill_pressure_factor": [1.6, 1.3]},
            "prefill.fill_pressure_factor: 2 values for 5 oil temperatures",
        ),
        ({"gearbox__rail_of": {**RAW["gearbox"]["rail_of"], "3": [5, 1]}}, "gearbox.rail_of: {'3': [5, 1]} not [rail"),
        ({"task__period_s": 2.0}, "task.period_s = 2.0: outside 0.0005 .. 0.02 s"),
    ],
)
def test_a_bad_calibration_is_refused_with_one_line_naming_the_key(changes, expected):
    with pytest.raises(CalibrationError) as err:
        calibration(_broken(**changes))
    lines = str(err.value).splitlines()
    assert len(lines) == 2 and lines[1].strip().startswith(expected), lines


def test_every_problem_is_listed_at_once():
    with pytest.raises(CalibrationError) as err:
        calibration(_broken(shift__sync_rpm=-5.0, launch__lock_rpm=None, dither__amplitude=3.0))
    assert len(str(err.value).splitlines()) == 4


def test_tcu_set_changes_the_typed_calibration_and_the_stub():
    cal = load_calibration(sets=("task.period_s=0.001", "shift.sync_rpm=25", "adaptation.enabled=false"))
    assert cal.shift.sync_rpm == 25.0 and isinstance(cal.shift.sync_rpm, float)  # an int written: a float
    assert cal.adaptation.enabled is False
    tcu = Tcu(cal)
    assert tcu.task_period_s == 0.001 and tcu.shift.sync_rpm == 25.0 and not tcu.adapt_on
    with pytest.raises(CalibrationError, match="no such calibration key"):
        load_calibration(sets=("shift.sync=3",))
    with pytest.raises(CalibrationError, match="expected section.key=value"):
        load_calibration(sets=("sync_rpm",))


def test_the_gearbox_layout_is_the_calibrations():
    layout = GearLayout(calibration(RAW))
    assert [layout.shaft_of(g) for g in ("1", "2", "3", "4", "5", "6", "7", "R")] == [0, 1, 0, 1, 0, 1, 0, 1]
    assert layout.lowest_forward(0) == "1" and layout.lowest_forward(1) == "2"
    # the same gearbox with the shafts' rails the other way round: the layout follows the calibration
    swapped = {g: [(r + 2) % 4, d] for g, (r, d) in RAW["gearbox"]["rail_of"].items()}
    other = GearLayout(calibration(_broken(gearbox__rail_of=swapped)))
    assert other.shaft_of("1") == 1 and other.lowest_forward(0) == "2"


def test_a_bad_tcu_set_stops_hil_run_before_it_starts(tmp_path):
    r = subprocess.run(
        [sys.executable, "-m", "hil.cli", "run", "upshift", "--bus", "virtual", "--out", str(tmp_path / "o")]
        + ["--no-plots", "--tcu-set", "shift.sync_rpm=-1"],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert r.returncode == 2
    assert "shift.sync_rpm = -1: outside" in r.stderr and "hil tcu-cal" in r.stderr
    assert not (tmp_path / "o" / "trace.log").exists()


class _ModeLog:
    """The stub, recording its drive mode after every step."""

    def __init__(self) -> None:
        self.inner = Tcu(h=0.002)
        self.task_period_s = self.inner.task_period_s
        self.modes: list[DriveMode] = []

    def step(self, t: float, inputs: Mapping[str, float], stale: frozenset[str]) -> Mapping[str, float]:
        out = self.inner.step(t, inputs, stale)
        if not self.modes or self.modes[-1] is not self.inner.mode:
            self.modes.append(self.inner.mode)
        return out


@pytest.mark.slow
def test_an_upshift_run_goes_through_the_drive_modes_in_order(tmp_path):
    from hil.runtime.run_spec import RunSpec
    from hil.runtime.session import run_in_virtual_time

    log = _ModeLog()
    run_in_virtual_time(RunSpec("upshift", tmp_path, plots=False, duration=12.0), tcu_factory=lambda: log)
    m = log.modes
    # SAFE until the plant's frames are in, then the launch, and the first shift back to DRIVE
    assert m[:5] == [DriveMode.SAFE, DriveMode.STANDSTILL, DriveMode.LAUNCH, DriveMode.DRIVE, DriveMode.SHIFT], m
    assert m[5] is DriveMode.DRIVE and DriveMode.SAFE not in m[1:] and DriveMode.RESUME not in m, m
