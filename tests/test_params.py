"""Parameter files: validated against the schema (units, physical ranges, sources), partial files on a base,
`--set` changes."""

from __future__ import annotations

import re
import subprocess
import sys

import pytest

from plant.params import PARAM_DIR, ParameterError, load_params

DETAILED = (PARAM_DIR / "detailed.toml").read_text()


def _file(tmp_path, text: str, name: str = "p.toml"):
    path = tmp_path / name
    path.write_text(text)
    return path


def test_a_missing_key_names_the_file_and_the_key(tmp_path):
    path = _file(tmp_path, re.sub(r"^mean_radius_m.*$", "", DETAILED, flags=re.M))
    with pytest.raises(ParameterError, match=r"p.toml: missing parameter clutch.mean_radius_m"):
        load_params(path)


def test_a_negative_magnitude_names_the_key_the_value_and_the_rule(tmp_path):
    path = _file(tmp_path, re.sub(r"^mean_radius_m = [0-9.]+", "mean_radius_m = -3", DETAILED, flags=re.M))
    with pytest.raises(
        ParameterError, match=r"clutch.mean_radius_m = -3 is out of range \(allowed 0.05 .. 0.2 m; source Q"
    ):
        load_params(path)


def test_a_wrong_unit_is_out_of_range(tmp_path):
    """Bar where Pa is meant: in range for a magnitude check, not for the schema."""
    with pytest.raises(
        ParameterError, match=r"supply.pump_on_below_pa = 45 is out of range \(allowed 1e\+06 .. 2e\+07 Pa"
    ):
        load_params("detailed", ("supply.pump_on_below_pa=45",))


def test_relations_between_keys_are_checked():
    with pytest.raises(ParameterError, match=r"friction.fade_start_degc = 250.0 must be below friction.fade_full_degc"):
        load_params("detailed", ("friction.fade_full_degc=200.0",))
    with pytest.raises(ParameterError, match=r"pump_on_below_pa = 5600000.0 must be below supply.pump_off_above_pa"):
        load_params("detailed", ("supply.pump_on_below_pa=56e5",))


def test_every_shipped_value_has_a_row_with_unit_range_and_source():
    from plant.param_schema import SCHEMA, Param, problems
    from plant.params import _flatten

    for name in ("detailed", "ideal"):
        flat = _flatten(load_params(name))
        assert sorted(flat) == sorted(SCHEMA) and problems(flat) == []
    for key, spec in SCHEMA.items():
        assert isinstance(spec, Param) and spec.tag in "QCES" and spec.unit, key
        if spec.kind in ("number", "integer", "numbers"):
            assert spec.lo is not None and spec.hi is not None and spec.lo < spec.hi, key
        if spec.tag in "QE":
            assert spec.source, f"{key}: a stated or estimated value needs its source or reason"


def test_a_misspelt_key_is_refused(tmp_path):
    path = _file(tmp_path, DETAILED.replace("mean_radius_m", "mean_radius_mm"))
    with pytest.raises(ParameterError, match=r"missing parameter clutch.mean_radius_m \(.*\) \(and 1 more\)"):
        load_params(path)


def test_a_partial_file_inherits_its_base(tmp_path):
    path = _file(tmp_path, 'base = "detailed"\n[clutch]\ntouch_point_m = 0.0015\n')
    prm, ref = load_params(path), load_params("detailed")
    assert prm["clutch"]["touch_point_m"] == 0.0015
    prm["clutch"]["touch_point_m"] = ref["clutch"]["touch_point_m"]
    assert prm == ref  # everything else from the base
    chained = _file(tmp_path, 'base = "p.toml"\n[vehicle]\nmass_kg = 1700.0\n', "q.toml")  # relative to the file
    assert load_params(chained)["clutch"]["touch_point_m"] == 0.0015


def test_set_changes_one_value_and_is_checked():
    assert load_params("detailed", ("clutch.touch_point_m=0.0015",))["clutch"]["touch_point_m"] == 0.0015
    assert load_params("detailed", ("gearbox.ratios.R=-4.0",))["gearbox"]["ratios"]["R"] == -4.0  # signed
    for bad, why in [
        ("clutch.touchpoint_m=0.0015", "unknown parameter clutch.touchpoint_m"),
        ("clutch.touch_point_m='x'", "needs a number"),
        ("clutch.touch_point_m=-1", "out of range"),
        ("clutch.touch_point_m", "is not section.key=value"),
    ]:
        with pytest.raises(ParameterError, match=why):
            load_params("detailed", (bad,))


def test_bad_parameters_end_hil_run_with_one_line(tmp_path):
    path = _file(tmp_path, re.sub(r"^mean_radius_m.*$", "", DETAILED, flags=re.M))
    for extra in (["--params", str(path)], ["--set", "clutch.mean_radius_m=-3"]):
        r = subprocess.run(
            [sys.executable, "-P", "-m", "hil.cli", "run", "idle", "--bus", "virtual", "--no-plots"]
            + ["--out", str(tmp_path / "out"), *extra],
            capture_output=True,
            text=True,
            timeout=120,
        )
        assert r.returncode == 2 and "Traceback" not in r.stderr
        assert r.stderr.strip().splitlines()[-1].startswith("hil: error: ") and "mean_radius_m" in r.stderr


def test_set_reaches_the_plant_in_a_run(tmp_path):
    from hil.runtime.run_spec import RunSpec
    from hil.runtime.session import run_in_virtual_time

    rep = run_in_virtual_time(RunSpec("idle", tmp_path, plots=False, duration=0.5, sets=("vehicle.mass_kg=1700.0",)))
    assert rep["params_set"] == ["vehicle.mass_kg=1700.0"]
