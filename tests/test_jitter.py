"""A bench's timing in virtual time (hil/can/jitter.py): every frame 0-1 cycle late at its receiver, the TCU's read
phase starting anywhere and drifting +-200 ppm. Reproducible bit for bit from a seed, so that what a free-running
bench does is a unit test: the up-shift, launch and kick-down pass their acceptance for 20 seeds each, and the
rail commands do not hunt (they reversed 300-1000 times a run before the rail loop was made one-sided)."""

from __future__ import annotations

import hashlib
import random

import pytest

from hil.can.jitter import JitterSpec, parse_jitter
from hil.runtime.run_spec import RunSpec
from hil.runtime.session import run_in_virtual_time
from tcu_stub.tcu import Tcu

SEEDS = range(20)
MAX_REVERSALS = 30  # per run, all four rails (phase-locked: 6 in the up-shift; hunting: 300-1000)


def _md5(path) -> str:
    return hashlib.md5(path.read_bytes()).hexdigest()


def test_a_seed_gives_the_same_run_bit_for_bit_and_another_seed_another(tmp_path):
    runs = {}
    for name, seed in (("a", 3), ("b", 3), ("c", 4)):
        rep = run_in_virtual_time(
            RunSpec("upshift", tmp_path / name, plots=False, duration=6.0, jitter=JitterSpec(seed))
        )
        runs[name] = (_md5(tmp_path / name / "trace.log"), rep["jitter"])
    assert runs["a"] == runs["b"]
    assert runs["a"][0] != runs["c"][0]
    assert abs(runs["a"][1]["drift_ppm"]) <= 200.0 and 0.0 <= runs["a"][1]["phase0_us"] < 2000.0


def test_jitter_texts_parse_and_bad_ones_say_what_is_wrong():
    assert parse_jitter("7") == JitterSpec(7)
    assert parse_jitter("7,drift=-150,latency=0.5,phase=0") == JitterSpec(7, 0.5, -150.0, False)
    for bad in ("x", "7,latency=9", "7,what=1"):
        with pytest.raises(ValueError, match="expected SEED"):
            parse_jitter(bad)


def test_the_rail_loop_does_not_hunt_on_a_position_a_cycle_old():
    """The stub's rail command against a rail that moves at 0.2 mm/ms at full command, whose position comes every
    20 ms and is read up to 20 ms late, commands every 10 ms: into gear and back to neutral, without reversing."""
    tcu = Tcu(h=0.002)
    rng = random.Random(1)
    for want, start in ((8.5, 0.0), (0.0, 8.5), (-8.5, 0.0), (0.0, -8.5)):
        x, seen, u, reversals, last = start, start, 0.0, 0, 0.0
        arrivals: list[tuple[float, float]] = []
        for ms in range(600):
            if ms % 20 == 0:  # a position frame, read up to one cycle late
                arrivals.append((ms + rng.uniform(0.0, 20.0), x))
            while arrivals and arrivals[0][0] <= ms:
                seen = arrivals.pop(0)[1]
            if ms % 10 == 0:
                u = tcu.rails.rail_command(want, seen)
                if u and last and (u > 0) != (last > 0):
                    reversals += 1
                last = u or last
            if abs(u) >= 0.05:  # the valve's dead band holds the rail
                x = max(-8.5, min(8.5, x + 0.2 * u))
        assert reversals == 0, (want, start)
        assert (abs(x) <= 1.0) if want == 0.0 else (abs(x - want) <= 0.5), (want, start, x)


def _diagnosed(trace) -> bool:
    from hil.analysis.safety import diagnosis
    from hil.can.contract import Contract
    from hil.traces.reader import decode_trace, read_candump

    return diagnosis(decode_trace(Contract.load(), read_candump(trace)), 0.0)["detected"]


@pytest.mark.slow
@pytest.mark.jitter
@pytest.mark.parametrize("seed", SEEDS)
@pytest.mark.parametrize("scenario", ["upshift", "launch", "kickdown"])
def test_the_closed_loop_passes_under_a_benchs_timing_for_20_seeds(tmp_path, scenario, seed):
    """Its whole acceptance (every safety criterion, no finding), no rail hunting, and no false diagnosis: the
    monitors stay silent on a nominal drive whatever the phase (tests/test_diagnosis.py fires each of them)."""
    rep = run_in_virtual_time(RunSpec(scenario, tmp_path, plots=False, jitter=JitterSpec(seed)))
    assert rep["acceptance"]["passed"], rep["acceptance"]["failures"]
    assert sum(rep["rail_command_reversals"].values()) <= MAX_REVERSALS, rep["rail_command_reversals"]
    assert not _diagnosed(tmp_path / "trace.log")
