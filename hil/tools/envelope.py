"""`hil envelope`: the up-shift run at the corners of the plant's variation, with the TCU stub learning.

Each corner is a set of `--set` changes to the plant (the TCU's calibration stays nominal). A corner runs
the up-shift twice in virtual time: first from nothing learnt (the TCU adapts as it goes: kiss point from
each fill, friction from controlled slip), then again with what it stored. The judge is the plant's, as for
`hil run`: the acceptance of the second run, and the shifts of the first run after its first three.
"""

from __future__ import annotations

import json
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

ADAPTATION_SHIFTS = 3  # shifts the TCU may spend learning before every shift must pass

CORNERS: dict[str, tuple[str, ...]] = {
    "nominal": (),
    "touch point -0.3 mm": ("clutch.touch_point_m=0.0011",),
    "touch point +0.5 mm": ("clutch.touch_point_m=0.0019",),
    "mu 0.25": ("friction.mu_kinetic=[0.24, 0.25, 0.26, 0.26, 0.25]",),
    "mu 0.40": ("friction.mu_kinetic=[0.39, 0.40, 0.41, 0.41, 0.40]",),
    "oil -10 degC": (
        "oil.temperature_degc=-10.0",
        "environment.ambient_degc=-10.0",
        "clutch_thermal.start_degc=-10.0",
    ),
    "oil -30 degC": (
        "oil.temperature_degc=-30.0",
        "environment.ambient_degc=-30.0",
        "clutch_thermal.start_degc=-30.0",
    ),
    "oil -40 degC": (
        "oil.temperature_degc=-40.0",
        "environment.ambient_degc=-40.0",
        "clutch_thermal.start_degc=-40.0",
    ),
    "oil 110 degC": ("oil.temperature_degc=110.0", "environment.ambient_degc=40.0", "clutch_thermal.start_degc=110.0"),
    # every corner has the ECU's torque error on (plant/engine_ecu.py: +3 %, +4 Nm); this one the other way
    "T_Engine -5 %, -10 Nm": ("engine_ecu.gain_error=-0.05", "engine_ecu.offset_nm=-10.0"),
    "worn lining (0.4 mm)": ("clutch_thermal.initial_wear_m=0.0004",),
}


def _shift_row(s: dict) -> dict:
    keys = ("from_gear", "to_gear", "completed", "duration_s", "prefill_s", "min_output_torque_ratio", "findings")
    return {k: s.get(k) for k in keys}


def _diagnosis(trace: Path) -> str | None:
    """The TCU's first diagnosis in a run (None: none): a corner of the envelope is no fault."""
    from hil.analysis.analyze import read_in_sim_time
    from hil.analysis.safety import diagnosis
    from hil.can.contract import Contract
    from hil.traces.reader import decode_trace

    contract = Contract.load()
    return diagnosis(decode_trace(contract, read_in_sim_time(trace, contract)[0]), 0.0)["tcu_fault"]


def run_corner(name: str, sets: tuple[str, ...], out: Path, scenario: str = "upshift") -> dict:
    from hil.analysis.acceptance import acceptance
    from hil.runtime.run_spec import RunSpec
    from hil.runtime.session import run_in_virtual_time
    from plant.scenario import load_scenario

    out.mkdir(parents=True, exist_ok=True)
    adapt = out / "tcu_adapt.json"
    adapt.unlink(missing_ok=True)
    first = run_in_virtual_time(RunSpec(scenario, out / "learning", plots=False, sets=sets, tcu_adapt=adapt))
    second = run_in_virtual_time(RunSpec(scenario, out / "adapted", plots=False, sets=sets, tcu_adapt=adapt))
    criteria = load_scenario(scenario).acceptance
    after = first.copy()
    after["shifts"] = first["shifts"][ADAPTATION_SHIFTS:]
    crit_after = {k: v for k, v in criteria.items() if k not in ("shifts", "final_gear")}
    return {
        "corner": name,
        "sets": list(sets),
        "learning_run": {
            "first_shift": _shift_row(first["shifts"][0]) if first["shifts"] else None,
            "last_shift": _shift_row(first["shifts"][-1]) if first["shifts"] else None,
            "passed_after_adaptation_shifts": acceptance(after, crit_after)["passed"],
            "acceptance": first["acceptance"],
            "diagnosis": _diagnosis(out / "learning" / "trace.log"),
        },
        "adapted_run": {
            "first_shift": _shift_row(second["shifts"][0]) if second["shifts"] else None,
            "last_shift": _shift_row(second["shifts"][-1]) if second["shifts"] else None,
            "acceptance": second["acceptance"],
            "diagnosis": _diagnosis(out / "adapted" / "trace.log"),
            "shifts": [_shift_row(s) for s in second["shifts"]],
            "safety_passed": all(c["ok"] for c in second.get("safety", {}).values()),
            "drivable_kmh": second.get("safety", {}).get("drivable", {}).get("value"),
        },
        "learnt": json.loads(adapt.read_text()),
    }


def run_envelope(out: Path, corners: list[str] | None = None, workers: int = 2) -> list[dict]:
    names = corners or list(CORNERS)
    with ProcessPoolExecutor(max_workers=workers) as pool:
        jobs = [pool.submit(run_corner, n, CORNERS[n], out / n.replace(" ", "_")) for n in names]
        rows = [j.result() for j in jobs]
    (out / "envelope.json").write_text(json.dumps(rows, indent=2))
    (out / "envelope.md").write_text(markdown(rows))
    return rows


def _fmt(s: dict | None) -> str:
    if s is None:
        return "-"
    if not s["completed"]:
        return f"{s['from_gear']}->{s['to_gear']} not completed"
    return (
        f"{s['from_gear']}->{s['to_gear']} {s['duration_s']:.3f} s, prefill {s['prefill_s']:.3f} s, "
        f"ratio {s['min_output_torque_ratio']}"
    )


def markdown(rows: list[dict]) -> str:
    lines = [
        "| corner | learning run: first shift | last shift | passes after 3 shifts | adapted run: first shift "
        "| last shift | acceptance | learnt touch offset K1/K2 (mm), friction K1/K2 |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        lr, ar, le = r["learning_run"], r["adapted_run"], r["learnt"]
        learnt = (
            f"{le['K1']['touch_offset_m'] * 1e3:+.3f}/{le['K2']['touch_offset_m'] * 1e3:+.3f}, "
            f"{le['K1']['friction_factor']:.3f}/{le['K2']['friction_factor']:.3f}"
        )
        lines.append(
            f"| {r['corner']} | {_fmt(lr['first_shift'])} | {_fmt(lr['last_shift'])} | "
            f"{'yes' if lr['passed_after_adaptation_shifts'] else 'NO'} | {_fmt(ar['first_shift'])} | "
            f"{_fmt(ar['last_shift'])} | {'passed' if ar['acceptance']['passed'] else 'FAILED'} | {learnt} |"
        )
    return "\n".join(lines) + "\n"
