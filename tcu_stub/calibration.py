"""The TCU stub's calibration as frozen typed sections, loaded from tcu_stub/params.toml and checked against its
schema (tcu_stub/cal_schema.py) at start-up, with one line per problem.

`load_calibration(path, sets)` reads a file and applies `--tcu-set section.key=value` changes on top;
`calibration(raw)` checks an already parsed mapping (tests change a copy of `load_tcu_params()`).
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any

from .cal_schema import SCHEMA, CalParam

PARAMS = Path(__file__).resolve().parent / "params.toml"


class CalibrationError(ValueError):
    """A calibration file or --tcu-set that does not fit the schema (one line per problem)."""


@dataclass(frozen=True)
class TaskCal:
    """[task]"""

    period_s: float


@dataclass(frozen=True)
class ClutchCharacteristicCal:
    """[clutch_characteristic]"""

    position_m: tuple[float, ...]
    capacity_nm: tuple[float, ...]
    touch_point_m: float
    touch_pressure_bar: float


@dataclass(frozen=True)
class InnerLoopCal:
    """[inner_loop]"""

    kp_per_bar: float
    ki_per_bar_s: float
    fill_kp_per_bar: float
    oil_temperature_degc: tuple[float, ...]
    active_gain_factor: tuple[float, ...]


@dataclass(frozen=True)
class OuterLoopCal:
    """[outer_loop]"""

    kp_bar_per_m: float
    ti_s: float
    max_pressure_bar: float


@dataclass(frozen=True)
class PrefillCal:
    """[prefill]"""

    fill_pressure_bar: float
    fast_fill_margin_m: float
    hold_pressure_margin_bar: float
    rest_speed_m_per_s: float
    rest_time_s: float
    rest_pressure_tolerance_bar: float
    timeout_s: float
    oil_temperature_degc: tuple[float, ...]
    fill_pressure_factor: tuple[float, ...]
    timeout_factor: tuple[float, ...]


@dataclass(frozen=True)
class EmptyingCal:
    """[emptying]"""

    done_pressure_bar: float
    timeout_s: float


@dataclass(frozen=True)
class DitherCal:
    """[dither]"""

    amplitude: float
    frequency_hz: float


@dataclass(frozen=True)
class ShiftCal:
    """[shift]"""

    torque_phase_s: float
    handover_lead: float
    handover_fraction: float
    handover_wait_s: float
    inertia_target_s: float
    sync_rpm: float
    sync_window_s: float
    sync_hold_s: float
    intervention_fraction: float
    landing_fraction: float
    landing_reserve: float
    inertia_integral_nm_per_rpm_s: float
    min_gear_time_s: float
    closed_margin: float
    closed_offset_nm: float
    up_rpm_base: float
    up_rpm_slope: float
    down_rpm_base: float
    down_rpm_slope: float
    up_margin_rpm: float
    lug_down_below_rpm: float
    power_on_above_nm: float
    min_reference_torque_nm: float
    flare_hold_fraction: float
    finish_hold_s: float
    preselect_hold_s: float


@dataclass(frozen=True)
class LaunchCal:
    """[launch]"""

    creep_torque_nm: float
    target_rpm_base: float
    target_rpm_slope: float
    speed_gain_nm_per_rpm: float
    lock_rpm: float
    open_below_kmh: float
    rollback_kmh: float
    hold_release_nm: float
    relaunch_below_rpm: float
    lock_min_rpm: float
    resume_min_rpm: float


@dataclass(frozen=True)
class GearActuatorCal:
    """[gear_actuator]"""

    gain_per_mm: float
    engaged_mm: float
    hold_band_mm: float
    engaged_threshold_mm: float
    neutral_mm: float
    neutral_fast_command: float
    neutral_slow_from_mm: float
    neutral_slow_command: float
    neutral_stop_mm: float


@dataclass(frozen=True)
class DriverCal:
    """[driver]"""

    pedal_on: float
    brake_on: float


@dataclass(frozen=True)
class GearboxCal:
    """[gearbox]"""

    ratios: dict[str, float]
    rail_of: dict[str, tuple[int, int]]


@dataclass(frozen=True)
class EngineCal:
    """[engine]"""

    inertia_kg_m2: float


@dataclass(frozen=True)
class FaultsCal:
    """[faults]"""

    rx_timeout_recover_s: float


@dataclass(frozen=True)
class AdaptationCal:
    """[adaptation]"""

    enabled: bool
    kiss_rest_offset_m: float
    kiss_gain: float
    kiss_limit_m: float
    friction_min_slip_rpm: float
    friction_min_torque_nm: float
    friction_time_constant_s: float
    friction_max_engine_accel_rad_s2: float
    friction_other_open_nm: float
    inertia_friction_gain: float
    inertia_friction_min_s: float
    friction_factor_min: float
    friction_factor_max: float


@dataclass(frozen=True)
class ThermalProtectionCal:
    """[thermal_protection]"""

    enabled: bool
    heat_capacity_j_per_k: float
    cooling_w_per_k: float
    start_degc: float
    hot_degc: float
    overheat_degc: float
    cooled_degc: float


@dataclass(frozen=True)
class DiagnosisCal:
    """[diagnosis]"""

    enabled: bool
    period_s: float
    uncommanded_s: float
    engaged_margin_m: float
    no_pressure_s: float
    pressure_error_bar: float
    over_pressure_s: float
    min_target_nm: float
    sensor_s: float
    sensor_margin_bar: float
    open_pressure_s: float
    open_pressure_margin_bar: float
    open_margin_m: float
    clamp_margin_bar: float
    stuck_pressure_bar: float
    stuck_travel_m: float
    reducer_s: float
    reducer_min_bar: float
    reducer_max_bar: float
    supply_ok_bar: float
    supply_min_bar: float
    supply_s: float
    speed_s: float
    speed_min_rpm: float
    speed_zero_rpm: float
    output_min_kmh: float
    rail_s: float
    rail_travel_mm: float
    rail_moving_command: float
    torque_limit_nm: float
    vent_settle_s: float


@dataclass(frozen=True)
class VehicleCal:
    """[vehicle]"""

    wheel_radius_m: float


@dataclass(frozen=True)
class Calibration:
    task: TaskCal
    clutch_characteristic: ClutchCharacteristicCal
    inner_loop: InnerLoopCal
    outer_loop: OuterLoopCal
    prefill: PrefillCal
    emptying: EmptyingCal
    dither: DitherCal
    shift: ShiftCal
    launch: LaunchCal
    gear_actuator: GearActuatorCal
    driver: DriverCal
    gearbox: GearboxCal
    engine: EngineCal
    faults: FaultsCal
    adaptation: AdaptationCal
    thermal_protection: ThermalProtectionCal
    diagnosis: DiagnosisCal
    vehicle: VehicleCal


SECTIONS = {
    "task": TaskCal,
    "clutch_characteristic": ClutchCharacteristicCal,
    "inner_loop": InnerLoopCal,
    "outer_loop": OuterLoopCal,
    "prefill": PrefillCal,
    "emptying": EmptyingCal,
    "dither": DitherCal,
    "shift": ShiftCal,
    "launch": LaunchCal,
    "gear_actuator": GearActuatorCal,
    "driver": DriverCal,
    "gearbox": GearboxCal,
    "engine": EngineCal,
    "faults": FaultsCal,
    "adaptation": AdaptationCal,
    "thermal_protection": ThermalProtectionCal,
    "diagnosis": DiagnosisCal,
    "vehicle": VehicleCal,
}


def load_tcu_params(path: str | Path | None = None) -> dict[str, Any]:
    """The calibration file as parsed TOML (unchecked: `calibration()` checks it)."""
    p = Path(path) if path is not None else PARAMS
    try:
        with open(p, "rb") as f:
            return tomllib.load(f)
    except OSError as exc:
        raise CalibrationError(f"{p}: {exc.strerror}") from None
    except tomllib.TOMLDecodeError as exc:
        raise CalibrationError(f"{p}: not TOML ({exc})") from None


def load_calibration(path: str | Path | None = None, sets: tuple[str, ...] = ()) -> Calibration:
    """The calibration of `path` (default tcu_stub/params.toml) with `sets` (section.key=value) applied, checked."""
    raw = load_tcu_params(path)
    for s in sets:
        apply_set(raw, s)
    return calibration(raw, str(path or PARAMS) + (f" with --tcu-set {' '.join(sets)}" if sets else ""))


def apply_set(raw: dict[str, Any], assignment: str) -> None:
    """One `section.key=value` change (the value in TOML syntax), in place; CalibrationError if the key is unknown."""
    key, eq, text = assignment.partition("=")
    key = key.strip()
    if not eq or key.count(".") != 1:
        raise CalibrationError(f"--tcu-set {assignment!r}: expected section.key=value")
    if key not in SCHEMA:
        raise CalibrationError(f"--tcu-set {key}: no such calibration key")
    try:
        value = tomllib.loads(f"v = {text.strip()}")["v"]
    except tomllib.TOMLDecodeError:
        raise CalibrationError(f"--tcu-set {key}: {text!r} is not a TOML value") from None
    section, name = key.split(".")
    raw.setdefault(section, {})[name] = value


def problems(raw: dict[str, Any]) -> list[str]:
    """Every key missing, unknown, of the wrong kind or out of its range."""
    flat = {f"{s}.{k}": v for s, sec in raw.items() if isinstance(sec, dict) for k, v in sec.items()}
    out = [f"{s}: not a section" for s, sec in raw.items() if not isinstance(sec, dict)]
    out += [f"{k}: unknown key" for k in flat if k not in SCHEMA]
    out += [f"{k}: missing" for k in SCHEMA if k not in flat]
    out += [msg for k, v in flat.items() if k in SCHEMA and (msg := _check(k, v, SCHEMA[k])) is not None]
    return out


def _number(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


def _in_range(v: float, spec: CalParam) -> bool:
    return (spec.lo is None or v >= spec.lo) and (spec.hi is None or v <= spec.hi)


def _check(key: str, v: Any, spec: CalParam) -> str | None:
    want = f"{spec.range_text()} ({spec.source})" if spec.lo is not None else spec.source
    if spec.kind == "bool":
        return None if isinstance(v, bool) else f"{key} = {v!r}: expected true or false"
    if spec.kind == "number":
        if not _number(v):
            return f"{key} = {v!r}: expected a number in {want}"
        return None if _in_range(v, spec) else f"{key} = {v!r}: outside {want}"
    if spec.kind == "numbers":
        if not isinstance(v, list) or not v or not all(_number(x) for x in v):
            return f"{key} = {v!r}: expected a list of numbers"
        out_of = [x for x in v if not _in_range(x, spec)]
        return f"{key}: {out_of} outside {want}" if out_of else None
    if not isinstance(v, dict) or not v:
        return f"{key} = {v!r}: expected a table of gears"
    if spec.kind == "ratios":
        bad = {g: r for g, r in v.items() if not _number(r) or not _in_range(r, spec) or r == 0}
        return f"{key}: {bad} not a non-zero ratio in {want}" if bad else None
    bad = {
        g: x
        for g, x in v.items()
        if not (isinstance(x, list) and len(x) == 2 and x[0] in (0, 1, 2, 3) and x[1] in (-1, 1))
    }
    return f"{key}: {bad} not [rail 0-3, direction -1 or 1]" if bad else None


def calibration(raw: dict[str, Any] | Calibration, origin: str = "the calibration") -> Calibration:
    """The typed, frozen calibration of a parsed file; CalibrationError listing every problem, one per line."""
    if isinstance(raw, Calibration):
        return raw
    bad = problems(raw)
    if bad:
        raise CalibrationError(f"{origin}:\n  " + "\n  ".join(bad))
    cross = _cross_checks(raw)
    if cross:
        raise CalibrationError(f"{origin}:\n  " + "\n  ".join(cross))
    parts = {}
    for f in fields(Calibration):
        cls = SECTIONS[f.name]
        parts[f.name] = cls(**{g.name: _typed(raw[f.name][g.name], g.type) for g in fields(cls)})
    return Calibration(**parts)


def _cross_checks(raw: dict[str, Any]) -> list[str]:
    """What one key's range cannot say: tables of equal length, a gear in both gearbox tables."""
    out = []
    pf = raw["prefill"]
    n = len(pf["oil_temperature_degc"])
    for k in ("fill_pressure_factor", "timeout_factor"):
        if len(pf[k]) != n:
            out.append(f"prefill.{k}: {len(pf[k])} values for {n} oil temperatures")
    il = raw["inner_loop"]
    if len(il["active_gain_factor"]) != len(il["oil_temperature_degc"]):
        out.append(
            f"inner_loop.active_gain_factor: {len(il['active_gain_factor'])} values for "
            f"{len(il['oil_temperature_degc'])} oil temperatures"
        )
    ch = raw["clutch_characteristic"]
    if len(ch["position_m"]) != len(ch["capacity_nm"]):
        out.append("clutch_characteristic: position_m and capacity_nm differ in length")
    gb = raw["gearbox"]
    if set(gb["ratios"]) != set(gb["rail_of"]):
        out.append(f"gearbox: ratios has gears {sorted(gb['ratios'])}, rail_of {sorted(gb['rail_of'])}")
    return out


def _typed(v: Any, annotation: Any) -> Any:
    """A TOML value as its section's field type (an int written for a float is a float)."""
    text = str(annotation)
    if text == "float":
        return float(v)
    if text == "bool":
        return bool(v)
    if text.startswith("tuple"):
        return tuple(float(x) for x in v)
    if "tuple[int, int]" in text:
        return {g: (int(x[0]), int(x[1])) for g, x in v.items()}
    return {g: float(x) for g, x in v.items()}
