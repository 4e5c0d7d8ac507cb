"""`hil campaign FILE.toml`: scenarios x parameter variants x faults x seeds in virtual time, on Dask.

Why Dask (distributed): the cases are independent Python functions that return a row, which is exactly what
`Client.map` schedules; `LocalCluster` gives worker processes on one machine with no setup, and the same code
runs on an existing cluster (`--scheduler tcp://HOST:8786`) whose workers have this package installed. Ray
would do as well but brings its own object store and a larger install for no gain here.

A campaign file:

    name = "envelope"
    scenarios = ["upshift"]
    duration_s = 20.0                        # optional: cut every scenario
    seeds = [0]                              # sensors.seed per case (noise is off unless a variant turns it on)
    jitter = true                            # optional: each seed is also a bench's timing (hil/can/jitter.py)
    timeout_s = 600                          # optional: wall seconds per case, then it is stopped (its row says so)
    faults = ["none", "valve_stuck:2@5=0.5"] # --fault texts; "none" for no fault
    [variants]
    corners = { nominal = [], "touch +0.5 mm" = ["clutch.touch_point_m=0.0019"] }
    grid = { "oil.temperature_degc" = [-10.0, 80.0] }          # every combination
    lhs = { samples = 8, seed = 1, ranges = { "clutch.touch_point_m" = [0.0011, 0.0019] } }
    [criteria]                               # on the KPIs of each case (hil.analysis.acceptance.acceptance keys)
    max_shift_s = 1.0
    safety = true                            # and the safety criteria of `hil faults`

Output directory: cases.parquet (one row per case: inputs, KPIs, pass/fail, wall time, code version),
cases/<key>.json (the stored result; a rerun skips a case whose key, a hash of the case and the code version, is
there), traces/<key>.log.gz, summary.md and its PNGs. One case's exception, its timeout or its lost worker is
its row's `error`; a rerun tries the timed-out and lost ones again.
"""

from __future__ import annotations

import functools
import gzip
import hashlib
import itertools
import json
import math
import shutil
import sys
import threading
import time
import tomllib
from pathlib import Path

import numpy as np

from hil.analysis.report import Report

CODE_PACKAGES = ("plant", "tcu_stub", "dbc", "hil")


class CampaignError(ValueError):
    """A campaign file that is missing, malformed or names what does not exist."""


@functools.cache
def code_version() -> str:
    """A hash of the code that computes a case (the installed packages' sources and data files)."""
    h = hashlib.sha256()
    for pkg in CODE_PACKAGES:
        root = Path(str(__import__(pkg).__file__)).resolve().parent
        for p in sorted(root.rglob("*")):
            if p.suffix in (".py", ".toml", ".dbc", ".csv") and "__pycache__" not in p.parts:
                h.update(str(p.relative_to(root.parent)).encode())
                h.update(p.read_bytes())
    return h.hexdigest()[:12]


def _lhs(samples: int, ranges: dict[str, list[float]], seed: int) -> list[tuple[str, ...]]:
    """Latin hypercube: each range cut into `samples` strata, one point per stratum, strata shuffled per key."""
    rng = np.random.default_rng(seed)
    cols = {}
    for key, (lo, hi) in ranges.items():
        u = (rng.permutation(samples) + rng.random(samples)) / samples
        cols[key] = lo + u * (hi - lo)
    return [tuple(f"{k}={float(cols[k][i]):.6g}" for k in ranges) for i in range(samples)]


def variants(spec: dict) -> dict[str, tuple[str, ...]]:
    """Variant name -> its --set texts, from corners, a grid and a Latin hypercube."""
    out: dict[str, tuple[str, ...]] = {}
    for name, sets in spec.get("corners", {}).items():
        out[str(name)] = tuple(str(s) for s in sets)
    grid = spec.get("grid", {})
    if grid:
        keys = list(grid)
        for combo in itertools.product(*(grid[k] for k in keys)):
            sets = tuple(f"{k}={v}" for k, v in zip(keys, combo))
            out["grid " + ", ".join(sets)] = sets
    lhs = spec.get("lhs")
    if lhs:
        for i, sets in enumerate(_lhs(int(lhs["samples"]), lhs["ranges"], int(lhs.get("seed", 0)))):
            out[f"lhs {i}"] = sets
    return out or {"nominal": ()}


def load_campaign(path: str | Path) -> dict:
    path = Path(path)
    if not path.is_file():
        raise CampaignError(f"campaign file not found: {path}")
    try:
        spec = tomllib.loads(path.read_text())
    except tomllib.TOMLDecodeError as exc:
        raise CampaignError(f"{path}: {exc}") from None
    known = {"name", "scenarios", "duration_s", "seeds", "faults", "variants", "criteria", "timeout_s", "jitter"}
    unknown = sorted(set(spec) - known)
    if unknown or not spec.get("scenarios"):
        raise CampaignError(f"{path}: needs 'scenarios'; unknown keys {unknown}")
    spec.setdefault("name", path.stem)
    return spec


def expand(spec: dict) -> list[dict]:
    """Every case of a campaign, checked before any runs (a bad --set or fault names its case)."""
    from hil.runtime.wiring import build_plant
    from plant.faults import FaultError
    from plant.params import ParameterError
    from plant.scenario import ScenarioError

    cases = []
    for scenario, (vname, sets), fault, seed in itertools.product(
        spec["scenarios"],
        variants(spec.get("variants", {})).items(),
        spec.get("faults", ["none"]),
        spec.get("seeds", [0]),
    ):
        faults = () if fault == "none" else (str(fault),)
        all_sets = (*sets, f"sensors.seed={int(seed)}")
        cases.append(
            {
                "scenario": str(scenario),
                "variant": vname,
                "sets": list(all_sets),
                "fault": str(fault),
                "faults": list(faults),
                "seed": int(seed),
                "duration_s": spec.get("duration_s"),
                "criteria": spec.get("criteria", {}),
            }
        )
        if spec.get("jitter"):  # (only then in the case: the keys of stored campaigns without it stay the same)
            cases[-1]["jitter"] = True
    for c in {(c["scenario"], tuple(c["sets"]), tuple(c["faults"])): c for c in cases}.values():
        try:
            build_plant(c["scenario"], "detailed", tuple(c["sets"]), tuple(c["faults"]))
        except (ScenarioError, ParameterError, FaultError) as exc:
            raise CampaignError(f"case {c['scenario']} / {c['variant']} / {c['fault']}: {exc}") from None
    return cases


def case_key(case: dict, version: str) -> str:
    return hashlib.sha256((json.dumps(case, sort_keys=True) + version).encode()).hexdigest()[:16]


def _kpis(rep: Report) -> dict:
    shifts = rep.get("shifts", [])
    done = [s for s in shifts if s["completed"]]
    ratios = [s["min_output_torque_ratio"] for s in done if s.get("min_output_torque_ratio") is not None]
    th = rep.get("clutch_thermal", {})
    return {
        "duration_s": rep["duration_s"],
        "shifts": len(shifts),
        "shifts_completed": len(done),
        "max_shift_s": max((s["duration_s"] for s in done), default=None),
        "max_prefill_s": max((s["prefill_s"] for s in done if s["prefill_s"] is not None), default=None),
        "min_torque_ratio": min(ratios, default=None),
        "max_jerk_mps3": max((s["peak_jerk_mps3"] for s in done), default=None),
        "final_gear": rep.get("final_gear"),
        "e2e_errors": rep["e2e_errors"],
        "timeouts": rep["timeouts"],
        "max_plate_degc": max(
            (th.get(k, {}).get("plate_degc", {}).get("max", -math.inf) for k in ("K1", "K2")), default=None
        ),
        "acceptance_passed": rep["acceptance"]["passed"],
    }


DEFAULT_CASE_LIMIT_S = 600.0  # wall seconds a case may take before it is stopped and recorded as timed out
#: errors a rerun tries again (the machine's, not the case's): a case over its time limit, a worker lost under it
RETRIED = ("WallTimeout", "WorkerLost")


def run_case(case: dict, out: str, limit_s: float | None = DEFAULT_CASE_LIMIT_S) -> dict:
    """One case, in this process: its row (never raises: an exception, or running longer than `limit_s` wall
    seconds, is the row's `error`)."""
    from hil.analysis import safety
    from hil.analysis.acceptance import acceptance
    from hil.analysis.analyze import read_in_sim_time
    from hil.can.contract import Contract
    from hil.can.jitter import JitterSpec
    from hil.runtime.run_spec import RunSpec
    from hil.runtime.session import run_in_virtual_time
    from hil.traces.reader import decode_trace
    from plant.faults import parse_fault
    from plant.params import load_params

    version = code_version()
    row = _row_head(case, version)
    key = row["key"]
    work = Path(out) / "work" / key
    t0 = time.perf_counter()
    try:
        rep = run_in_virtual_time(
            RunSpec(
                case["scenario"],
                work,
                plots=False,
                duration=case["duration_s"],
                sets=tuple(case["sets"]),
                faults=tuple(case["faults"]),
                jitter=JitterSpec(int(case["seed"])) if case.get("jitter") else None,
            ),
            wall_limit_s=limit_s,
        )
        row.update(_kpis(rep))
        # a campaign's [criteria] replace the scenario's own acceptance (a fault makes the up-shift fail its own);
        # without a [criteria] table the scenario's acceptance is the verdict
        # a campaign's [criteria] replace the scenario's own KPI criteria (a fault makes the up-shift fail its own);
        # what every run must show (no finding, E2E error, timeout, failed safety criterion) applies either way.
        # `safety = true`: the safety criteria judged from the fault's onset, where a faulty car need not drive
        criteria = dict(case["criteria"])
        check_safety = bool(criteria.pop("safety", False))
        if check_safety:
            contract = Contract.load()
            trace = read_in_sim_time(work / "trace.log", contract)[0]
            dec = decode_trace(contract, trace)
            onset = min((parse_fault(f).at_s for f in case["faults"]), default=0.0)
            rev = float(load_params("detailed", tuple(case["sets"]))["engine"]["rev_limit_rpm"])
            crit = safety.criteria(dec, rev, None, onset, losses=safety.input_losses(contract, trace))
            rep = {**rep, "safety": crit}
            row.update({f"safety_{k}": v["ok"] for k, v in crit.items()})
            row.update({k if k.startswith("tcu_") else f"tcu_{k}": v for k, v in safety.diagnosis(dec, onset).items()})
        verdict = (
            acceptance(rep, criteria, judge_shifts=not check_safety) if criteria or check_safety else rep["acceptance"]
        )
        row["criteria_passed"] = verdict["passed"]
        row["failures"] = "; ".join(verdict["failures"])
        traces = Path(out) / "traces"
        traces.mkdir(parents=True, exist_ok=True)
        with open(work / "trace.log", "rb") as src, gzip.open(traces / f"{key}.log.gz", "wb", compresslevel=6) as dst:
            shutil.copyfileobj(src, dst)
        row["passed"] = bool(row["criteria_passed"])
        row["error"] = ""
    except Exception as exc:  # noqa: BLE001 - a case's failure is its row, never the campaign's
        row.update(passed=False, error=f"{type(exc).__name__}: {exc}")
    finally:
        shutil.rmtree(work, ignore_errors=True)
    row["wall_s"] = round(time.perf_counter() - t0, 3)
    _store(row, Path(out))
    return row


def _row_head(case: dict, version: str) -> dict:
    """What every row starts with: the case's key, the code version and the case's inputs."""
    row: dict = {"key": case_key(case, version), "code_version": version}
    row.update({k: case[k] for k in ("scenario", "variant", "fault", "seed")}, sets=" ".join(case["sets"]))
    return row


def _store(row: dict, out: Path) -> None:
    stored = out / "cases"
    stored.mkdir(parents=True, exist_ok=True)
    (stored / f"{row['key']}.json").write_text(json.dumps(row, default=str))


def _lost_row(case: dict, version: str, exc: BaseException, out: Path) -> dict:
    """The row of a case whose worker died under it (Dask gave up on it: KilledWorker) or whose result never came."""
    row = _row_head(case, version)
    row.update(passed=False, error=f"WorkerLost: {type(exc).__name__}: {exc}", wall_s=None)
    _store(row, out)
    return row


def _progress(done: int, total: int, t0: float, skipped: int) -> None:
    ran = done - skipped
    elapsed = time.perf_counter() - t0
    eta = elapsed / ran * (total - done) if ran else math.nan
    sys.stderr.write(f"\r  {done}/{total} cases ({skipped} stored), {elapsed:6.0f} s, ETA {eta:6.0f} s   ")
    sys.stderr.flush()


def run_campaign(
    path: str | Path,
    out: Path,
    scheduler: str | None = None,
    workers: int | None = None,
    limit_s: float | None = None,
    timing: dict[str, float] | None = None,
) -> list[dict]:
    """Run (or resume) a campaign; returns every case's row and writes cases.parquet and the summary. Each case
    may take `limit_s` wall seconds (default: the file's timeout_s, else DEFAULT_CASE_LIMIT_S); a rerun skips
    the stored cases except those that timed out or lost their worker. `timing`, if given, gets the wall seconds
    of the run's phases: cluster_start_s, cases_s (first case submitted to last result), cluster_stop_s and
    summary_s (the table and the summary's figures)."""
    phase = time.perf_counter
    import os

    from dask.distributed import Client, LocalCluster, as_completed

    spec = load_campaign(path)
    cases = expand(spec)
    out.mkdir(parents=True, exist_ok=True)
    version = code_version()
    stored_dir = out / "cases"
    rows: dict[str, dict] = {}
    todo = []
    for c in cases:
        key = case_key(c, version)
        f = stored_dir / f"{key}.json"
        stored = json.loads(f.read_text()) if f.is_file() else None
        if stored is not None and not str(stored.get("error", "")).startswith(RETRIED):
            rows[key] = stored
        else:
            todo.append(c)
    if limit_s is None:
        limit_s = float(spec.get("timeout_s", DEFAULT_CASE_LIMIT_S))
    t0 = time.perf_counter()
    skipped = len(rows)
    cluster = None
    clock: dict[str, float] = {}
    if todo:
        clock["start"] = phase()
        if scheduler:
            client = Client(scheduler)
        else:
            n = workers or os.cpu_count() or 1
            cluster = LocalCluster(n_workers=n, threads_per_worker=1, processes=True, dashboard_address=None)
            client = Client(cluster)
        clock["cases"] = phase()
        # the summary's libraries imported while the workers run the cases (0.4 s of pyarrow and matplotlib)
        threading.Thread(target=_import_summary_libraries, daemon=True).start()
        try:
            futures = client.map(run_case, todo, out=str(out.resolve()), limit_s=limit_s, pure=False)
            case_of = dict(zip(futures, todo))
            for fut in as_completed(futures):
                try:
                    row = fut.result()
                except Exception as exc:  # noqa: BLE001 - a worker killed under a case: that case's row
                    row = _lost_row(case_of[fut], version, exc, out)
                rows[row["key"]] = row
                _progress(len(rows), len(cases), t0, skipped)
            sys.stderr.write("\n")
        finally:
            clock["stop"] = phase()
            client.close()
            if cluster is not None:
                cluster.close()
            clock["summary"] = phase()
    shutil.rmtree(out / "work", ignore_errors=True)
    ordered = [rows[case_key(c, version)] for c in cases]
    write_table(ordered, out / "cases.parquet")
    from hil.tools.campaign_summary import summarise

    summarise(spec, ordered, out)
    if timing is not None and clock:
        timing.update(
            cluster_start_s=clock["cases"] - clock["start"],
            cases_s=clock["stop"] - clock["cases"],
            cluster_stop_s=clock["summary"] - clock["stop"],
            summary_s=phase() - clock["summary"],
        )
    return ordered


def _import_summary_libraries() -> None:
    import matplotlib

    matplotlib.use("Agg")  # as the summary does, before pyplot: never a GUI backend, and not from this thread
    import matplotlib.pyplot  # noqa: F401
    import pyarrow.parquet  # noqa: F401


def write_table(rows: list[dict], path: Path) -> None:
    import pyarrow as pa
    import pyarrow.parquet as pq

    keys = list(dict.fromkeys(k for r in rows for k in r))
    cols = {k: [r.get(k) for r in rows] for k in keys}
    for k, v in cols.items():  # one type per column: mixed or object columns as text
        kinds = {type(x) for x in v if x is not None}
        if len(kinds) > 1 and not kinds <= {int, float}:
            cols[k] = [None if x is None else str(x) for x in v]
    pq.write_table(pa.table(cols), path)
