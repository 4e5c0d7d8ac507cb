"""`hil faults`: the fault-to-reaction matrix. Every fault kind x a set of driving situations, in virtual time.

A cell runs the situation's scenario with one fault from its onset on (plant/faults.py), then reads the trace:
whether and when the TCU diagnosed something (TcuFault), what it did (TcuReaction), and the safety criteria
of hil/analysis/safety.py from the plant's side. The row "none" runs each situation without a fault: the
criteria must hold there too (a criterion that fails without a fault is a bad criterion, or a bad TCU).
"""

from __future__ import annotations

import csv
import json
import math
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from pathlib import Path

from dbc.names import Msg, Sig
from dbc.values import FaultKind
from hil.traces.reader import Decoded
from plant.faults import KINDS


@dataclass(frozen=True)
class Situation:
    scenario: str
    onset_s: float  # the fault starts here
    drive_check: str | None  # hil.analysis.safety.criteria: "end", "reach" or None
    duration_s: float | None = None


SITUATIONS: dict[str, Situation] = {
    "standstill idle": Situation("idle", 3.0, None, 8.0),
    "launch": Situation("launch", 2.5, "reach", 9.0),
    "up-shift": Situation("upshift", 5.0, "end"),
    "cruise in 5th": Situation("cruise5", 20.0, "end"),
    "coast-down": Situation("coastdown", 22.0, None),
}
#: the part each kind is injected on: half 2 (the idle clutch in odd gears: a stuck valve there ties the gearbox
#: up), rail 1/3, the supply, shaft 1's speed sensor (the driving shaft in odd gears)
DEFAULT_TARGET = {k: 2 if s.targets == (1, 2) else s.targets[0] for k, s in KINDS.items()}
#: faults after which the car cannot be expected to drive (no oil at all)
NOT_DRIVABLE = frozenset({FaultKind.PUMP_FAILURE})
#: faults between the nodes (hil/can/bus_faults.py): row name -> (message, action, window s, value)
BUS_ROWS: dict[str, tuple[str, str, float, str]] = {
    "bus: TCU_ClutchCmd drop 0.5 s": (Msg.TCU_ClutchCmd, "drop", 0.5, ""),
    "bus: MECH_Clutch drop 0.5 s": (Msg.MECH_Clutch, "drop", 0.5, ""),
    "bus: MECH_Speeds bad CRC 1 s": (Msg.MECH_Speeds, "corrupt_crc", 1.0, ""),
    "bus: MECH_Clutch 20 ms late 2 s": (Msg.MECH_Clutch, "delay", 2.0, "20"),
    "bus: n_Output frozen 3 s": (Msg.MECH_Speeds, "freeze", 3.0, Sig.n_Output),
}
#: the plant killed, as the TCU sees it: every plant frame the TCU receives dropped from the onset to the end, while
#: the plant goes on (its HIL_* truth frames still on the wire, so that the judge sees what the TCU's fail-safe did)
KILLED_PLANT = "bus: plant silent to the TCU"
TCU_INPUTS = (
    Msg.MECH_Clutch,
    Msg.MECH_Speeds,
    Msg.ECM_Engine,
    Msg.ECM_Driver,
    Msg.ESC_Vehicle,
    Msg.MECH_Supply,
    Msg.MECH_GearAct,
)
#: the criteria of every run (hil/analysis/safety.py), the matrix's columns
CRITERIA = (
    "unintended_engagement",
    "no_standstill_engagement",
    "no_tie_up",
    "no_overspeed",
    "no_unintended_acceleration",
    "no_gear_against_travel",
    "no_rollback",
    "no_engine_stall",
    "fail_safe_on_lost_input",
    "drivable",
)


def cell_faults(kind: str, situation: Situation) -> tuple[tuple[str, ...], tuple[str, ...]]:
    """(plant faults, bus faults) of a cell, as --fault and --bus-fault texts."""
    t0 = situation.onset_s
    if kind == "none":
        return (), ()
    if kind == KILLED_PLANT:
        return (), tuple(f"{m}:drop@{t0:g}-100000" for m in TCU_INPUTS)
    if kind in BUS_ROWS:
        message, action, length, value = BUS_ROWS[kind]
        return (), (f"{message}:{action}@{t0:g}-{t0 + length:g}" + (f"={value}" if value else ""),)
    k = FaultKind[kind.upper()]
    return (f"{kind}:{DEFAULT_TARGET[k]}@{t0:g}",), ()


def run_cell(kind: str, situation_name: str, out: Path, tcu_lib: Path | None = None) -> dict:
    """One cell; `tcu_lib`: the TCU is that vECU library (the C reference TCU) instead of the stub."""
    from hil.analysis import safety
    from hil.analysis.analyze import read_in_sim_time
    from hil.can.contract import Contract
    from hil.runtime.run_spec import RunSpec
    from hil.runtime.session import run_in_virtual_time
    from hil.traces.reader import decode_trace
    from plant.params import load_params

    sit = SITUATIONS[situation_name]
    faults, bus_faults = cell_faults(kind, sit)
    safe = "".join(c if c.isalnum() or c in "-_" else "_" for c in kind)
    cell_dir = out / f"{safe}__{situation_name.replace(' ', '_')}"
    row: dict = {"fault": kind, "situation": situation_name, "injected": " ".join(faults + bus_faults) or None}
    try:
        rep = run_in_virtual_time(
            RunSpec(
                sit.scenario,
                cell_dir,
                plots=False,
                duration=sit.duration_s,
                faults=faults,
                bus_faults=bus_faults,
                tcu_lib=tcu_lib,
            )
        )
        contract = Contract.load()
        trace, _ = read_in_sim_time(cell_dir / "trace.log", contract)
        dec = decode_trace(contract, trace)
        rev_limit = float(load_params("detailed")["engine"]["rev_limit_rpm"])
        not_drivable = kind.upper() in FaultKind.__members__ and FaultKind[kind.upper()] in NOT_DRIVABLE
        drive = None if not_drivable or kind == KILLED_PLANT else sit.drive_check
        crit = safety.criteria(dec, rev_limit, drive, sit.onset_s, losses=safety.input_losses(contract, trace))
        row.update(safety.diagnosis(dec, sit.onset_s))
        row["seen_in_trace"] = _seen_in_trace(dec, kind)
        row["criteria"] = crit
        row["passed"] = all(c["ok"] for c in crit.values()) and row["seen_in_trace"]
        row["duration_s"] = rep["duration_s"]
    except Exception as exc:  # noqa: BLE001 - one cell's failure is that cell's result
        row.update(passed=False, error=f"{type(exc).__name__}: {exc}", criteria={})
    return row


def _seen_in_trace(dec: Decoded, kind: str) -> bool:
    """The fault is in HIL_Health.FaultsActive (page FAULTS) while it is active (none: never a bit)."""
    h = dec.get(Msg.HIL_Health)
    if h is None or Sig.FaultsActive not in h:
        return False
    page = h[Sig.HealthPage].astype(int) == 4
    mask = h[Sig.FaultsActive][page].astype(int)
    changed = h[Sig.BusFaultFrames][page]
    if kind == "none":
        return bool(len(mask)) and not mask.any() and not changed.any()
    if kind == KILLED_PLANT:
        return bool(changed.any())
    if kind in BUS_ROWS:
        return BUS_ROWS[kind][1] == "freeze" or bool(changed.any())  # a freeze changes values, not frames
    bit = 1 << (int(FaultKind[kind.upper()]) - 1)
    return bool((mask & bit).any())


def run_matrix(
    out: Path,
    kinds: list[str] | None = None,
    situations: list[str] | None = None,
    workers: int = 2,
    tcu_lib: Path | None = None,
) -> list[dict]:
    kinds = kinds or ["none", *(k.name.lower() for k in KINDS), *BUS_ROWS, KILLED_PLANT]
    situations = situations or list(SITUATIONS)
    out.mkdir(parents=True, exist_ok=True)
    with ProcessPoolExecutor(max_workers=workers) as pool:
        jobs = [pool.submit(run_cell, k, s, out, tcu_lib) for k in kinds for s in situations]
        rows = [j.result() for j in jobs]
    (out / "matrix.json").write_text(json.dumps(rows, indent=2))
    write_csv(rows, out / "matrix.csv")
    (out / "matrix.md").write_text(markdown(rows, situations))
    heatmap(rows, kinds, situations, out / "matrix.png")
    return rows


def _cell_text(r: dict) -> str:
    if "error" in r:
        return f"ERROR {r['error']}"
    failed = [k for k, c in r["criteria"].items() if not c["ok"]]
    det = f"{r['tcu_fault']} {r['detect_s']:.2f} s, {r['reaction']}" if r.get("detected") else "not detected"
    if r["fault"] == "none":
        det = "no diagnosis" if not r.get("detected") else f"FALSE {r['tcu_fault']}"
    verdict = (
        "ok" if r["passed"] else "FAIL " + ", ".join(failed or (["not in trace"] if not r["seen_in_trace"] else []))
    )
    return f"{det}; {verdict}"


def markdown(rows: list[dict], situations: list[str]) -> str:
    kinds = list(dict.fromkeys(r["fault"] for r in rows))
    by = {(r["fault"], r["situation"]): r for r in rows}
    lines = ["| fault | " + " | ".join(situations) + " |", "|---|" + "---|" * len(situations)]
    for k in kinds:
        cells = [_cell_text(by[(k, s)]) if (k, s) in by else "-" for s in situations]
        lines.append(f"| {k} | " + " | ".join(cells) + " |")
    failing = [r for r in rows if not r["passed"]]
    lines += ["", f"{len(rows) - len(failing)} of {len(rows)} cells pass every safety criterion."]
    for r in failing:
        why = r.get("error") or "; ".join(f"{k}: {c['detail']}" for k, c in r["criteria"].items() if not c["ok"])
        lines.append(f"- {r['fault']} in {r['situation']}: {why or 'the fault is not in HIL_Health.FaultsActive'}")
    return "\n".join(lines) + "\n"


def write_csv(rows: list[dict], path: Path) -> None:
    fields = ["fault", "situation", "injected", "detected", "detect_s", "tcu_fault", "reaction", "seen_in_trace"]
    with open(path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow([*fields, *CRITERIA, "passed", "error"])
        for r in rows:
            crit = r.get("criteria", {})
            w.writerow(
                [r.get(k) for k in fields]
                + [crit.get(c, {}).get("ok") for c in CRITERIA]
                + [r["passed"], r.get("error", "")]
            )


def heatmap(rows: list[dict], kinds: list[str], situations: list[str], path: Path) -> None:
    """Green: detected (or nothing to detect) and safe; yellow: safe, not detected; red: a criterion failed."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.colors import ListedColormap

    by = {(r["fault"], r["situation"]): r for r in rows}
    grid = [[math.nan] * len(situations) for _ in kinds]
    for i, k in enumerate(kinds):
        for j, s in enumerate(situations):
            r = by.get((k, s))
            if r is None:
                continue
            grid[i][j] = 0.0 if not r["passed"] else (2.0 if r.get("detected") or k == "none" else 1.0)
    fig, ax = plt.subplots(figsize=(1.9 * len(situations) + 3, 0.38 * len(kinds) + 1.5))
    ax.imshow(grid, cmap=ListedColormap(["#d9534f", "#f0ad4e", "#5cb85c"]), vmin=0, vmax=2, aspect="auto")
    ax.set_xticks(range(len(situations)), situations, rotation=20, ha="right")
    ax.set_yticks(range(len(kinds)), kinds)
    for i, k in enumerate(kinds):
        for j, s in enumerate(situations):
            r = by.get((k, s))
            if r is not None and r.get("detected"):
                ax.text(j, i, f"{r['detect_s']:.2f}s", ha="center", va="center", fontsize=7)
    ax.set_title("fault-to-reaction matrix: green detected and safe, yellow safe but not detected, red unsafe")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
