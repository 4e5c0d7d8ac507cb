"""The benchmarks' plumbing (not their figures: those depend on the machine)."""

from hil.tools.bench_realtime import run as run_realtime_bench


def test_realtime_bench_measures_the_closed_loop_through_a_shift_beside_a_bare_loop():
    res = run_realtime_bench(seconds=0.3, block=50)
    bare, plant = res["bare_sleep_loop"]["steps"], res["plant_and_tcu_loop"]["steps"]
    assert bare + plant == 600 and abs(bare - plant) <= 2  # (a block's first step counts with the one before)
    assert res["plant_sim_s"] == [4.0, 4.3]  # simulated time advanced only in the plant's blocks, from 4.0 s
    ex, sh = res["step_execution"], res["step_execution_in_shifts"]
    assert ex["steps"] == 300 and 0 < sh["steps"] < 300  # the 1->2 shift is requested at 4.19 s: inside
    assert ex["p99_utilisation"] == round(ex["exec_p99_us"] / 1000, 4)
    assert ex["exec_p50_us"] <= ex["exec_p99_us"] <= ex["exec_max_us"]


def test_pure_python_baseline_runs_the_sources_interpreted(tmp_path):
    """The baseline of `hil bench` (compiled_speedup): the installed packages' .py files, no extension modules."""
    from hil.tools.bench import _pure_python_rtf, copy_python_sources

    src = copy_python_sources(tmp_path)
    assert (src / "plant" / "model.py").is_file() and (src / "dbc" / "dct.dbc").is_file()
    assert not list(src.rglob("*.so"))
    assert _pure_python_rtf(0.2) > 0.0


def test_the_plant_alone_baseline_does_the_closed_loops_work():
    """`hil bench`'s plant alone is stepped with the inputs the closed loop gave the plant: it ends in the same
    outputs, so the ratio of the two compares the same physics with and without nodes, bus and TCU."""
    from hil.tools.bench import plant_alone_rtf

    rtf, same = plant_alone_rtf(1.0)
    assert same and rtf > 0.0


def test_campaign_bench_finds_the_campaign_size_that_reaches_a_speed_up():
    """Known answers: 2 s fixed on 1 worker, 3 s on 2; 1 s a case alone, 0.5 s on two. n cases give
    (2 + n) / (3 + n / 2) >= 1.9 from n = (1.9 * 3 - 2) / (1 - 1.9 * 0.5) = 74 on; a cases phase that cannot reach
    the target alone gives None."""
    from hil.tools.bench_campaign import _cases_for

    assert _cases_for(1.9, {1: 2.0, 2: 3.0}, {1: 1.0, 2: 0.5}) == 74
    assert (2 + 74) / (3 + 37) >= 1.9 > (2 + 73) / (3 + 36.5)
    assert _cases_for(1.9, {1: 2.0, 2: 3.0}, {1: 1.0, 2: 0.6}) is None


def test_run_bench_times_the_whole_run_and_its_bare_loop_over_the_same_steps(tmp_path):
    from hil.tools.bench import run_overhead

    res = run_overhead("upshift", tmp_path, duration=1.0)
    assert res["simulated_s"] == 1.0
    assert (tmp_path / "report.json").is_file() and (tmp_path / "trace.log").is_file()
    assert list(tmp_path.glob("*.png"))  # the whole run draws its plots
    assert res["whole_run_s"] >= res["run_loop_s"] > 0 and res["bare_loop_s"] > 0
    assert res["whole_to_bare_loop"] > 0
