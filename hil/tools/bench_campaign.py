"""`hil bench campaign`: the same small campaign on 1 and on 2 local Dask workers in one run.

Reports the end-to-end wall time of each (cluster start included), the speed-up (1 worker / 2 workers), and the
scheduling overhead per case: (1-worker wall - the cases' own wall time) / cases.
"""

from __future__ import annotations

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


def run(out: Path, samples: int = 4, duration: float = 10.0) -> dict:
    from hil.tools.campaign import run_campaign

    out.mkdir(parents=True, exist_ok=True)
    path = out / "bench_campaign.toml"
    path.write_text(CAMPAIGN.format(samples=samples, duration=duration))
    res: dict = {"cases": samples * 4, "simulated_s_per_case": duration}
    for workers in (1, 2):
        d = out / f"workers{workers}"
        shutil.rmtree(d, ignore_errors=True)  # no stored results: every case runs
        t0 = time.perf_counter()
        rows = run_campaign(path, d, workers=workers)
        wall = time.perf_counter() - t0
        res[f"wall_s_{workers}_workers"] = round(wall, 2)
        res[f"case_wall_s_sum_{workers}_workers"] = round(sum(r["wall_s"] for r in rows), 2)
        if workers == 1:
            res["overhead_per_case_s"] = round((wall - sum(r["wall_s"] for r in rows)) / len(rows), 3)
    res["speedup_2_over_1"] = round(res["wall_s_1_workers"] / res["wall_s_2_workers"], 2)
    return res
