"""The benchmarks' plumbing (not their figures: those depend on the machine)."""

from hil.bench_realtime import run as run_realtime_bench


def test_realtime_bench_alternates_plant_and_bare_blocks_in_one_schedule():
    res = run_realtime_bench(seconds=0.3, block=50)
    bare, plant = res["bare_sleep_loop"]["steps"], res["plant_loop"]["steps"]
    assert bare + plant == 600 and abs(bare - plant) <= 2  # (a block's first step counts with the one before)
    assert res["plant_sim_s"] == 0.3  # simulated time advanced only in the plant's blocks
    assert res["p99_ratio"] > 0 and res["target_p99_ratio"] == 1.5


def test_pure_python_baseline_runs_the_sources_interpreted(tmp_path):
    """The baseline of `hil bench` (compiled_speedup): the installed packages' .py files, no extension modules."""
    from hil.bench import _pure_python_rtf, copy_python_sources

    src = copy_python_sources(tmp_path)
    assert (src / "plant" / "model.py").is_file() and (src / "dbc" / "dct.dbc").is_file()
    assert not list(src.rglob("*.so"))
    assert _pure_python_rtf(0.2) > 0.0
