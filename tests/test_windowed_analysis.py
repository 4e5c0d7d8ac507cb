"""hil analyze of a long trace in windows (hil.analysis.windowed): the same report as the whole trace gives, with
the memory of a window. Small windows (a few thousand frames, 3 s of margin) cut these short runs into many, so
that every edge case of the merges (runs of a condition, E2E counters, bus-load bins, jitter percentiles, valve
bursts, rail command signs, lost inputs) crosses window edges many times."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from hil.analysis import windowed
from hil.analysis.analyze import analyze
from hil.analysis.merge import LongestRun, ValueCounts
from hil.analysis.safety import longest_run
from hil.runtime.run_spec import RunSpec
from hil.runtime.session import run_in_virtual_time
from hil.traces.reader import read_candump
from hil.traces.windows import Unwindowable, read_windows

pytestmark = pytest.mark.xdist_group("test_windowed_analysis")  # one module fixture: its tests on one worker

SMALL = (4000, 3.0)  # frames per window core, margin s


def _epoch_copies(src: Path, dst: Path, copies: int = 3) -> Path:
    """The run's frames end to end `copies` times with wall-clock stamps, as a logger of a bench records restarts."""
    lines = src.read_text().splitlines()
    times = [float(line[1 : line.index(")")]) for line in lines]
    period = times[-1] + 0.002
    with open(dst, "w") as f:
        for rep in range(copies):
            base = 1_700_000_000.0 + rep * period
            f.write("".join(f"({base + t:.6f}{line[line.index(')') :]}\n" for t, line in zip(times, lines)))
    return dst


@pytest.fixture(scope="module")
def traces(tmp_path_factory) -> dict[str, Path]:
    root = tmp_path_factory.mktemp("windowed")
    out = {}
    for name, spec in (
        ("upshift", RunSpec("upshift", root / "upshift", plots=False)),
        ("lost_input", RunSpec("upshift", root / "lost", plots=False, bus_faults=("MECH_Clutch:drop@10-11",))),
        ("launch", RunSpec("launch", root / "launch", plots=False)),
    ):
        run_in_virtual_time(spec)
        out[name] = spec.out_dir / "trace.log"
    out["epoch_copies"] = _epoch_copies(out["upshift"], root / "copies.log")
    return out


@pytest.mark.parametrize("name", ["upshift", "lost_input", "launch", "epoch_copies"])
def test_a_trace_in_small_windows_gives_the_whole_traces_report(traces, contract, name):
    path = traces[name]
    # really cut: the windowed analysis ran (it returns the whole Trace only when the trace fits one window)
    got = windowed.analyze_windows(path, contract, None, 1.0, None, 6500.0, *SMALL)
    assert isinstance(got, dict)
    assert analyze(str(path), window=SMALL) == analyze(str(path))


@pytest.mark.parametrize("name", ["upshift", "epoch_copies"])
def test_a_trace_recorded_at_another_speed_is_read_in_simulated_time_once(traces, name):
    """--speed 0.5: every time from the first frame, halved, whether the trace fits one window or is cut."""
    path = str(traces[name])
    whole, cut = analyze(path, speed=0.5), analyze(path, speed=0.5, window=SMALL)
    assert whole == cut
    assert whole["messages"]["ECM_Driver"]["mean_period_ms"] == pytest.approx(10.0, abs=0.01)  # its 20 ms cycle
    assert whole["shifts"][0]["t_request_s"] == pytest.approx(analyze(path)["shifts"][0]["t_request_s"] * 0.5, abs=1e-3)


def test_the_lost_input_and_the_shifts_are_judged_across_window_edges(traces):
    rep = analyze(str(traces["lost_input"]), window=SMALL)
    assert "1 loss(es)" in rep["safety"]["fail_safe_on_lost_input"]["detail"]
    assert rep["e2e"]["MECH_Clutch"]["OK"] > 0 and rep["timeouts"] >= 1
    assert [s["completed"] for s in analyze(str(traces["upshift"]), window=SMALL)["shifts"]] == [True] * 6


def test_the_cores_tile_the_trace_and_a_window_holds_its_margins(traces):
    path = traces["epoch_copies"]
    whole = read_candump(path)
    wins = list(read_windows(path, *SMALL))
    assert len(wins) > 20 and wins[0].first and wins[-1].last
    in_cores = 0
    margin = SMALL[1]
    for w in wins:
        lo, hi = w.core
        for fid, fr in w.trace.frames.items():
            t_all = whole.frames[fid].t
            in_cores += int(np.sum((fr.t >= lo) & (fr.t < hi)))
            # every frame of the core and its margins, and at most the sender's last one before them
            near = t_all[(t_all >= lo - margin) & (t_all < hi + margin)]
            assert np.array_equal(fr.t[fr.t >= lo - margin], near)
            assert int(np.sum(fr.t < lo - margin)) == (1 if np.any(t_all < lo - margin) else 0)
        # bounded: the core's frames and two margins (~2000 frames a second on this bus), never the whole file
        assert w.trace.n_frames < SMALL[0] + 2 * margin * 2500 + 100
    assert in_cores == whole.n_frames
    assert wins[-1].trace.lines == whole.lines


def _rewrite(src: Path, dst: Path, change) -> Path:
    lines = src.read_text().splitlines()
    dst.write_text("".join(change(i, line) + "\n" for i, line in enumerate(lines)))
    return dst


def _paused(_i: int, line: str) -> str:
    """Every sender silent for 3 s after 20 s, and for 2.5 s after 31 s (a stalled emulator)."""
    t = float(line[1 : line.index(")")])
    t += (3.0 if t > 20.0 else 0.0) + (2.5 if t > 31.0 else 0.0)
    return f"({t:.6f}{line[line.index(')') :]}"


def test_bus_wide_pauses_are_found_over_the_windows_and_closed_as_in_the_whole_trace(traces, contract, tmp_path):
    path = _rewrite(traces["upshift"], tmp_path / "paused.log", _paused)
    got = windowed.analyze_windows(path, contract, None, 1.0, None, 6500.0, *SMALL)
    assert isinstance(got, dict) and got["bus_pauses"]["count"] == 2
    rep = analyze(str(path), window=SMALL, plots_dir=str(tmp_path / "cut"))
    whole = analyze(str(path), plots_dir=str(tmp_path / "whole"))
    assert [Path(p).name for p in rep.pop("plots")] == [Path(p).name for p in whole.pop("plots")]
    assert rep == whole
    assert rep["bus_pauses"] == {"count": 2, "total_s": pytest.approx(5.5, abs=0.01)} and rep["timeouts"] == 0


def test_traces_that_cannot_be_cut_are_read_whole(traces, contract, tmp_path):
    def swapped(i: int, line: str) -> str:  # one frame 30 s late in the file
        t = float(line[1 : line.index(")")])
        return f"({t - 30.0 if i == 60000 else t:.6f}{line[line.index(')') :]}"

    path = _rewrite(traces["upshift"], tmp_path / "swapped.log", swapped)
    with pytest.raises(Unwindowable):
        windowed.analyze_windows(path, contract, None, 1.0, None, 6500.0, *SMALL)
    assert analyze(str(path), window=SMALL) == analyze(str(path))
    screen = Path(__file__).parent / "data" / "candump_screen.txt"
    with pytest.raises(Unwindowable):
        windowed.analyze_windows(screen, contract, None, 1.0, None, 6500.0, 2, 0.001)


def test_value_counts_give_numpys_percentiles_and_median_to_the_bit():
    rng = np.random.default_rng(7)
    for _ in range(500):
        n = int(rng.integers(1, 300))
        x = np.round(rng.normal(size=n) * rng.choice([1.0, 10.0, 1000.0]), int(rng.integers(0, 4)))
        cuts = np.sort(rng.integers(0, n + 1, size=int(rng.integers(1, 5))))
        vc = ValueCounts()
        for a, b in zip(np.r_[0, cuts], np.r_[cuts, n]):
            vc.add(x[a:b])
        assert vc.n == n
        assert (vc.percentile([50, 99]) == np.percentile(x, [50, 99])).all()
        assert (vc.percentile([0, 1, 25, 75, 100]) == np.percentile(x, [0, 1, 25, 75, 100])).all()
        assert vc.median() == np.median(x) and vc.max() == x.max()


def test_the_longest_run_across_window_edges_is_the_whole_series_one():
    rng = np.random.default_rng(3)
    for _ in range(500):
        n = int(rng.integers(1, 200))
        mask = rng.random(n) < rng.random()
        t = np.cumsum(rng.random(n))
        cuts = np.sort(rng.integers(0, n + 1, size=int(rng.integers(1, 6))))
        run, weighted = LongestRun(), LongestRun()
        w = np.where(mask, rng.random(n), 0.0)
        for a, b in zip(np.r_[0, cuts], np.r_[cuts, n]):
            run.feed(mask[a:b], t[a:b])
            weighted.feed(mask[a:b], t[a:b], w[a:b])
        assert run.result() == longest_run(mask, t)
        m = np.r_[False, mask, False]
        edges = np.flatnonzero(m[1:] != m[:-1])
        sums = [float(w[s:e].sum()) for s, e in zip(edges[0::2], edges[1::2])]
        best, _ = weighted.result()
        assert best == pytest.approx(max(sums, default=0.0), abs=1e-9) and not math.isnan(best)


def test_figures_of_a_trace_in_windows_are_drawn_from_its_reduced_signals(traces, tmp_path):
    path = str(traces["upshift"])
    cut = analyze(path, window=SMALL, plots_dir=str(tmp_path / "cut"), signals=["p_Supply"])
    whole = analyze(path, plots_dir=str(tmp_path / "whole"), signals=["p_Supply"])
    names = [Path(p).name for p in cut.pop("plots")]
    assert names == [Path(p).name for p in whole.pop("plots")]
    assert "figure10_shift_34.png" in names and "signals.png" in names
    assert cut == whole
    import matplotlib.image

    for name in names:  # drawn: lines in the first colour of the cycle (#1f77b4) on every figure
        img = matplotlib.image.imread(tmp_path / "cut" / name)[..., :3]
        blue = np.abs(img - np.array([0x1F, 0x77, 0xB4]) / 255.0).max(axis=-1) < 0.05
        assert int(blue.sum()) > 200, name
