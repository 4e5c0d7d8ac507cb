"""The benchmarks' plumbing (not their figures: those depend on the machine)."""

from hil.bench_realtime import run as run_realtime_bench


def test_realtime_bench_alternates_plant_and_bare_blocks_in_one_schedule():
    res = run_realtime_bench(seconds=0.3, block=50)
    assert res["bare_sleep_loop"]["steps"] == 300 and res["plant_loop"]["steps"] == 300
    assert res["plant_sim_s"] == 0.3  # simulated time advanced only in the plant's blocks
    assert res["p99_ratio"] > 0 and res["target_p99_ratio"] == 1.5
