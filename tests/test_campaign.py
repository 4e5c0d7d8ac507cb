"""Issue 15: campaigns on Dask. A real LocalCluster of processes, and a cluster of separate `dask scheduler` and
`dask worker` processes; the same KPIs from either and from a serial run."""

from __future__ import annotations

import json
import shutil
import socket
import subprocess
import time

import numpy as np
import pytest

from hil.tools.campaign import (
    CampaignError,
    _lhs,
    case_key,
    code_version,
    expand,
    load_campaign,
    run_campaign,
    run_case,
)

SMALL = """
name = "small"
scenarios = ["upshift"]
duration_s = 5.5
faults = ["none", "valve_stuck:2@5=0.5"]
[variants.corners]
nominal = []
"oil 110 degC" = ["oil.temperature_degc=110.0"]
[criteria]
max_prefill_s = 0.3
safety = true
"""
KPI_KEYS = ("duration_s", "shifts", "max_shift_s", "max_prefill_s", "min_torque_ratio", "max_jerk_mps3", "passed")


def _write(tmp_path, text=SMALL):
    path = tmp_path / "c.toml"
    path.write_text(text)
    return path


def test_variants_expand_to_corners_grid_and_a_latin_hypercube(tmp_path):
    spec = load_campaign(
        _write(
            tmp_path,
            'scenarios = ["upshift"]\nfaults = ["none", "pump_weak:0@2"]\nseeds = [0, 1]\n'
            '[variants.corners]\na = []\n[variants.grid]\n"oil.temperature_degc" = [0.0, 80.0]\n'
            '"clutch.touch_point_m" = [0.0013, 0.0015]\n'
            '[variants.lhs]\nsamples = 5\nranges = { "oil.temperature_degc" = [0.0, 100.0] }\n',
        )
    )
    cases = expand(spec)
    assert len(cases) == (1 + 4 + 5) * 2 * 2
    assert {c["seed"] for c in cases} == {0, 1} and all(c["sets"][-1].startswith("sensors.seed=") for c in cases)
    pts = np.array([float(s[0].split("=")[1]) for s in _lhs(10, {"x": [0.0, 100.0]}, 3)])
    assert sorted((pts // 10).astype(int)) == list(range(10))  # one point in each of the ten strata
    assert len({case_key(c, "v") for c in cases}) == len(cases)
    with pytest.raises(CampaignError, match="needs 'scenarios'"):
        load_campaign(_write(tmp_path, 'name = "x"\n'))
    with pytest.raises(CampaignError, match="no_such"):
        expand(load_campaign(_write(tmp_path, 'scenarios = ["upshift"]\nfaults = ["no_such:1@2"]\n')))


def test_a_failing_case_is_its_row_not_the_campaigns(tmp_path):
    row = run_case(
        {
            "scenario": "no_such_scenario",
            "variant": "v",
            "fault": "none",
            "seed": 0,
            "sets": [],
            "faults": [],
            "duration_s": 1.0,
            "criteria": {},
        },
        str(tmp_path),
    )
    assert row["passed"] is False and "no_such_scenario" in row["error"]
    assert json.loads((tmp_path / "cases" / f"{row['key']}.json").read_text())["error"] == row["error"]


def test_a_case_over_its_time_limit_is_stopped_and_tried_again_by_a_rerun(tmp_path):
    """The limit is on wall time (the run checks it every 500 steps): a case over it is its row's WallTimeout, its
    trace flushed and the campaign goes on; a rerun with a limit it can meet runs it again."""
    case = expand(load_campaign(_write(tmp_path)))[0]
    row = run_case(case, str(tmp_path), limit_s=1e-9)
    assert row["passed"] is False and row["error"].startswith("WallTimeout: stopped after")
    assert "of 5.5 s simulated" in row["error"]
    again = run_case(case, str(tmp_path), limit_s=600.0)
    assert again["error"] == "" and again["key"] == row["key"]


@pytest.mark.slow
def test_a_campaign_on_a_local_cluster_of_processes_resumes_and_equals_a_serial_run(tmp_path):
    path = _write(tmp_path)
    rows = run_campaign(path, tmp_path / "out", workers=2)
    assert len(rows) == 4 and all(not r["error"] for r in rows), rows
    by = {(r["variant"], r["fault"]): r for r in rows}
    assert by[("nominal", "valve_stuck:2@5=0.5")]["tcu_fault"] == "VALVE_K2"
    assert all(r["passed"] for r in rows), [r["failures"] for r in rows]
    assert all(r["code_version"] == code_version() for r in rows)
    out = tmp_path / "out"
    for name in ("cases.parquet", "summary.md", "kpi_distributions.png", "pass_fail.png"):
        assert (out / name).stat().st_size > 0, name
    assert len(list((out / "traces").glob("*.log.gz"))) == 4
    import pyarrow.parquet as pq

    table = pq.read_table(out / "cases.parquet").to_pylist()
    assert [t["key"] for t in table] == [r["key"] for r in rows]
    # resumable: a rerun finds every case stored and runs none
    stamps = {p.name: p.stat().st_mtime_ns for p in (out / "cases").iterdir()}
    again = run_campaign(path, out, workers=2)
    assert again == rows and stamps == {p.name: p.stat().st_mtime_ns for p in (out / "cases").iterdir()}
    # ... except a case that timed out (or lost its worker) last time: that one runs again, alone
    timed_out = out / "cases" / f"{rows[1]['key']}.json"
    timed_out.write_text(json.dumps({**rows[1], "passed": False, "error": "WallTimeout: stopped after 600.0 s"}))
    stamps = {p.name: p.stat().st_mtime_ns for p in (out / "cases").iterdir()}
    rerun = run_campaign(path, out, workers=1)
    assert [{k: v for k, v in r.items() if k != "wall_s"} for r in rerun] == [
        {k: v for k, v in r.items() if k != "wall_s"} for r in rows
    ]
    changed = {n for n, ns in stamps.items() if (out / "cases" / n).stat().st_mtime_ns != ns}
    assert changed == {timed_out.name}
    # bit-identical KPIs from a serial run in this process
    case = next(c for c in expand(load_campaign(path)) if c["variant"] == "oil 110 degC" and c["fault"] == "none")
    serial = run_case(case, str(tmp_path / "serial"))
    cluster = by[("oil 110 degC", "none")]
    assert {k: serial[k] for k in KPI_KEYS} == {k: cluster[k] for k in KPI_KEYS}


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.mark.slow
@pytest.mark.skipif(shutil.which("dask") is None, reason="the dask command line (distributed) is not installed")
def test_a_campaign_on_separate_scheduler_and_worker_processes(tmp_path):
    port = _free_port()
    addr = f"tcp://127.0.0.1:{port}"
    sched = subprocess.Popen(
        ["dask", "scheduler", "--host", "127.0.0.1", "--port", str(port), "--no-dashboard"],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
    )
    worker = None
    try:
        from dask.distributed import Client

        deadline = time.time() + 60
        while True:  # the scheduler is up when a client can connect
            try:
                Client(addr, timeout=2).close()
                break
            except OSError:
                assert time.time() < deadline and sched.poll() is None, "dask scheduler did not start"
                time.sleep(0.5)
        worker = subprocess.Popen(
            ["dask", "worker", addr, "--nworkers", "2", "--nthreads", "1", "--no-dashboard"],
            stdout=subprocess.DEVNULL,
            stderr=subprocess.PIPE,
            text=True,
        )
        with Client(addr) as c:
            c.wait_for_workers(2, timeout=60)
        rows = run_campaign(_write(tmp_path), tmp_path / "remote", scheduler=addr)
        local = [run_case(c, str(tmp_path / "serial")) for c in expand(load_campaign(_write(tmp_path)))]
        assert [{k: r[k] for k in KPI_KEYS} for r in rows] == [{k: r[k] for k in KPI_KEYS} for r in local]
    finally:
        for p in (worker, sched):
            if p is not None:
                p.terminate()
                try:
                    p.wait(timeout=20)
                except subprocess.TimeoutExpired:
                    p.kill()


def test_safety_true_still_applies_what_every_run_must_show(tmp_path, monkeypatch):
    """A case judged by `[criteria] safety = true` fails on a timeout (a check of every run) and on a failed safety
    criterion, but not on a shift its fault kept from completing. The run is replaced by a synthetic trace."""
    import sys
    from pathlib import Path

    import hil.runtime.session as session

    sys.path.insert(0, str(Path(__file__).parent))
    from synthetic import SyntheticTrace, steps

    def fake_run(scenario, work, timeouts=0, tie_up=False, **kwargs):
        work.mkdir(parents=True, exist_ok=True)
        tr = SyntheticTrace(2.0)
        if tie_up:
            tr["T_K2"] = steps(0.0, (0.5, 60.0))
        tr.write(work / "trace.log")
        shift = {"from_gear": "1", "to_gear": "2", "t_request_s": 1.0, "completed": False, "outcome": "not completed"}
        return {
            "duration_s": 2.0,
            "shifts": [{**shift, "failure": "gear 2 never engaged", "findings": []}],
            "e2e_errors": 0,
            "timeouts": timeouts,
            "acceptance": {"passed": False, "failures": []},
        }

    case = {**expand(load_campaign(_write(tmp_path)))[0], "criteria": {"safety": True}}
    for kwargs, passed, why in (
        ({}, True, ""),
        ({"timeouts": 2}, False, "timeouts: 2"),
        ({"tie_up": True}, False, "safety no_tie_up"),
    ):
        monkeypatch.setattr(
            session,
            "run_in_virtual_time",
            lambda spec, kw=kwargs, **k: fake_run(spec.scenario, spec.out_dir, **kw, **k),
        )
        row = run_case(case, str(tmp_path / str(len(kwargs)) / why.replace(" ", "_")))
        assert row["error"] == "" and row["passed"] is passed, row
        assert why in row["failures"]


def test_seeds_as_a_benchs_timing(tmp_path):
    """`jitter = true`: each seed is also a bench's timing; two seeds give two different, passing runs."""
    import hashlib

    text = SMALL.replace('faults = ["none", "valve_stuck:2@5=0.5"]', 'faults = ["none"]\nseeds = [1, 2]\njitter = true')
    cases = [c for c in expand(load_campaign(_write(tmp_path, text))) if c["variant"] == "nominal"]
    assert [(c["seed"], c.get("jitter")) for c in cases] == [(1, True), (2, True)]
    rows = [run_case(c, str(tmp_path / str(c["seed"]))) for c in cases]
    assert all(r["error"] == "" for r in rows), rows
    digests = {hashlib.md5((tmp_path / str(c["seed"]) / "traces" / f"{r['key']}.log.gz").read_bytes()).hexdigest()
               for c, r in zip(cases, rows)}  # fmt: skip
    assert len(digests) == 2
