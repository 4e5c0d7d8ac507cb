"""`hil bench campaign`: the same small campaign on 1 and on 2 local Dask workers in one run.

Reports the end-to-end wall time of each (cluster start included), the speed-up (1 worker / 2 workers), and the
overhead per case on each: (wall - the cases' own wall time / workers) / cases.
"""

from __future__ import annotations

import math
import shutil
import time
from pathlib import Path

CAMPAIGN = """
name = "bench"
scenarios = ["upshift"]
duration_s = {duration}
faults = ["none", "valve_stuck:2@5=0.5", "speed_dropout:1@5", "pump_weak:0@5=0.3"]
[variants.lhs]
samples = {samples}
seed = 3
ranges = {{ "clutch.touch_point_m" = [0.0012, 0.0017] }}
"""


def _one(path: Path, out: Path, workers: int) -> dict:
    """One run of the campaign on `workers`: its end-to-end wall s, its phases' (run_campaign's timing) and the
    cases' own wall s summed."""
    from hil.tools.campaign import run_campaign

    shutil.rmtree(out, ignore_errors=True)  # no stored results: every case runs
    timing: dict[str, float] = {}
    t0 = time.perf_counter()
    rows = run_campaign(path, out, workers=workers, timing=timing)
    return {"wall_s": time.perf_counter() - t0, **timing, "case_sum_s": sum(r["wall_s"] for r in rows), "n": len(rows)}


def run(out: Path, samples: int = 16, duration: float = 10.0, rounds: int = 2) -> dict:
    """The campaign on 1 and on 2 workers in turns, `rounds` times, the order swapped each round (1-2, 2-1, ...)
    so that neither side always runs first, on a cold cache or a warm CPU; each side's best round is its
    figure, every round is reported."""
    out.mkdir(parents=True, exist_ok=True)
    path = out / "bench_campaign.toml"
    path.write_text(CAMPAIGN.format(samples=samples, duration=duration))
    res: dict = {"cases": samples * 4, "simulated_s_per_case": duration}
    import matplotlib.pyplot  # noqa: F401 - the summary's and the table's imports, once before any round
    import pyarrow.parquet  # noqa: F401

    got: dict[int, list[dict]] = {1: [], 2: []}
    for r in range(rounds):
        for workers in (1, 2) if r % 2 == 0 else (2, 1):
            got[workers].append(_one(path, out / f"workers{workers}", workers))
    best: dict[int, dict] = {}
    for workers, runs in got.items():
        b = best[workers] = min(runs, key=lambda x: x["wall_s"])
        res[f"workers_{workers}"] = {
            "wall_s": round(b["wall_s"], 2),
            "rounds_wall_s": [round(x["wall_s"], 2) for x in runs],
            # the fixed costs, once per campaign whatever its size
            "cluster_start_s": round(b["cluster_start_s"], 2),
            "cluster_stop_s": round(b["cluster_stop_s"], 2),
            "table_and_summary_s": round(b["summary_s"], 2),
            # first case submitted to last result, and the cases' own run times summed
            "cases_s": round(b["cases_s"], 2),
            "case_wall_sum_s": round(b["case_sum_s"], 2),
            # what scheduling adds to each case: the workers' busy time in the cases phase beyond the cases' own
            "scheduling_overhead_per_case_ms": round((b["cases_s"] * workers - b["case_sum_s"]) / b["n"] * 1e3, 1),
        }
    # the cases phase is what grows with a campaign (thousands of cases); the fixed costs are paid once
    res["speedup_cases_2_over_1"] = round(best[1]["cases_s"] / best[2]["cases_s"], 2)
    res["speedup_end_to_end_2_over_1"] = round(best[1]["wall_s"] / best[2]["wall_s"], 2)
    fixed = {w: b["wall_s"] - b["cases_s"] for w, b in best.items()}
    per_case = {w: b["cases_s"] / b["n"] for w, b in best.items()}
    res["cases_for_end_to_end_1_9x"] = _cases_for(1.9, fixed, per_case)
    # the ceiling of the cases phase on this machine: a case's own run time with two running at once against alone
    # (shared cache, memory bandwidth, clock); 2 / that is the most two workers can give
    slowdown = (best[2]["case_sum_s"] / best[2]["n"]) / (best[1]["case_sum_s"] / best[1]["n"])
    res["case_slowdown_two_at_once"] = round(slowdown, 3)
    res["speedup_ceiling_2_workers"] = round(2.0 / slowdown, 2)
    res["target_speedup"] = 1.9
    return res


def _cases_for(target: float, fixed: dict[int, float], per_case: dict[int, float]) -> int | None:
    """How many cases a campaign needs for its end-to-end speed-up to reach `target`, from this run's fixed
    costs and time per case on each side (None: the cases phase alone does not reach it)."""
    gain = per_case[1] - target * per_case[2]
    if gain <= 0:
        return None
    return max(1, math.ceil((target * fixed[2] - fixed[1]) / gain))
