"""A run's inputs as one frozen RunSpec, checked before anything starts; the report as a type."""

import dataclasses
from pathlib import Path

import pytest

from hil.analysis.acceptance import acceptance
from hil.analysis.report import Report
from hil.runtime.run_spec import BusSpec, RunSpec


def test_a_spec_is_frozen_and_holds_tuples(tmp_path):
    spec = RunSpec("upshift", str(tmp_path), sets=["clutch.touch_point_m=0.0016"], faults=[])  # type: ignore[arg-type]
    assert spec.sets == ("clutch.touch_point_m=0.0016",) and spec.faults == () and spec.out_dir == tmp_path
    with pytest.raises(dataclasses.FrozenInstanceError):
        spec.scenario = "launch"  # type: ignore[misc]
    assert dataclasses.replace(spec, duration=5.0).duration == 5.0 and spec.duration is None
    assert BusSpec("socketcan", "vcan0", rt_args=["--max-lag-ms", "50"]).rt_args == ("--max-lag-ms", "50")  # type: ignore[arg-type]
    assert spec.stub and not RunSpec("upshift", tmp_path, tcu_cmd="my_tcu").stub


@pytest.mark.parametrize(
    ("change", "match"),
    [
        ({"scenario": "no_such_scenario"}, "no_such_scenario"),
        ({"sets": ("clutch.touch_point_m=9",)}, "clutch.touch_point_m"),
        ({"tcu_sets": ("shift.no_such_key=1",)}, "shift.no_such_key"),
        ({"params": "no_such_params"}, "no_such_params"),
    ],
)
def test_a_bad_input_is_one_error_before_anything_is_written(tmp_path, change, match):
    from hil.runtime.session import run_in_virtual_time

    out = tmp_path / "out"
    with pytest.raises(Exception, match=match) as exc:
        run_in_virtual_time(dataclasses.replace(RunSpec("upshift", out, plots=False), **change))
    assert "\n" not in str(exc.value) and not out.exists()


def test_each_runner_refuses_what_only_the_other_can_run(tmp_path):
    from hil.runtime.session import run_in_virtual_time, run_on_bus

    with pytest.raises(ValueError, match="run_on_bus"):
        run_in_virtual_time(RunSpec("upshift", tmp_path, tcu_cmd="my_tcu"))
    with pytest.raises(ValueError, match="run_in_virtual_time"):
        run_on_bus(RunSpec("upshift", tmp_path, tcu_lib=Path("x.so")), BusSpec("socketcan", "vcan0"))
    assert not any(tmp_path.iterdir())


def test_acceptance_reads_a_typed_report():
    rep: Report = {"shifts": [], "timeouts": 2, "run_failures": ["the tcu process wrote no statistics"]}
    got = acceptance(rep, {})
    assert got == {"passed": False, "failures": ["timeouts: 2", "the tcu process wrote no statistics"]}
    assert acceptance({"shifts": []}, {}) == {"passed": True, "failures": []}
