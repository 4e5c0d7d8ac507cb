"""`hil bench`: speed of the closed loop in virtual time, and of its parts, each against a baseline
measured in the same run (real time for the loop; cantools for the codec)."""

from __future__ import annotations

import contextlib
import time
from collections.abc import Iterator
from pathlib import Path

from dbc.names import Msg, Sig
from hil.can.codec import Codec
from hil.can.contract import Contract
from hil.can.virtual_hub import VirtualCanHub
from hil.runtime.node import Node
from plant.model import ALL_GROUPS


def _codec_ratio(contract: Contract, n: int = 20000) -> dict:
    codec = Codec(contract)
    spec = contract.messages[Msg.MECH_Clutch]
    vals = {Sig.p_Cyl1: 10.0, Sig.p_Cyl2: 2.5, Sig.s_C1: 0.0015, Sig.s_C2: 0.0001}
    full = {**vals, Sig.MECH_Clutch_CRC: 0, Sig.MECH_Clutch_Counter: 0}
    t0 = time.perf_counter()
    for _ in range(n):
        spec.message.encode(full, strict=True)
    t_ct_enc = time.perf_counter() - t0
    t0 = time.perf_counter()
    for _ in range(n):
        data = codec.encode(Msg.MECH_Clutch, vals)
    t_enc = time.perf_counter() - t0
    t0 = time.perf_counter()
    for _ in range(n):
        spec.message.decode(data)
    t_ct_dec = time.perf_counter() - t0
    rx = Codec(contract)
    frames = [codec.encode(Msg.MECH_Clutch, vals) for _ in range(n)]
    t0 = time.perf_counter()
    for d in frames:
        rx.decode(spec.frame_id, d)
    t_dec = time.perf_counter() - t0
    return {
        "encode_frames_per_s": round(n / t_enc),
        "cantools_encode_frames_per_s": round(n / t_ct_enc),
        "encode_ratio": round(t_ct_enc / t_enc, 2),
        "decode_frames_per_s": round(n / t_dec),
        "cantools_decode_frames_per_s": round(n / t_ct_dec),
        "decode_ratio": round(t_ct_dec / t_dec, 2),
        "note": "ours include E2E (CRC, counter) and range checks; cantools' do not",
    }


def _plant_idle(seconds: float) -> float:
    """Simulated s per wall s of the plant stepped with every command zero (the cheapest step: nothing moves)."""
    from hil.runtime.runners import gc_paused
    from plant.model import Plant

    plant = Plant("detailed", "upshift")
    cmd = {Sig.S_CCV1: 0.0, Sig.S_CCV2: 0.0, Sig.S_GA1: 0.0, Sig.S_GA2: 0.0, Sig.S_GA3: 0.0, Sig.S_GA4: 0.0}
    n = int(seconds * 1000)
    with gc_paused():
        t0 = time.perf_counter()
        for k in range(n):
            plant.step(k * 1e-3, cmd)
        return seconds / (time.perf_counter() - t0)


class _Recording:
    """A model between the node and the plant that keeps what the node gives it at each step."""

    def __init__(self, model) -> None:
        self.model = model
        self.steps: list[tuple[dict[str, float], frozenset[str], int]] = []

    def step(self, t: float, inputs, stale: frozenset[str], groups: int = ALL_GROUPS):
        self.steps.append((dict(inputs), stale, groups))
        return self.model.step(t, inputs, stale, groups)


def plant_inputs_of_closed_loop(seconds: float) -> tuple[list[tuple[dict[str, float], frozenset[str], int]], dict]:
    """What the plant node gave its model at each step of the up-shift closed loop, (inputs, stale, the output
    groups due), and the plant's outputs at the end (every one)."""
    with upshift_closed_loop() as (hub, plant, tcu):
        rec = _Recording(plant.model)
        plant.model = rec
        for k in range(int(seconds * 1000)):
            hub.advance(k * 1_000_000)
            plant.tick(k)
            tcu.tick(k)
        return rec.steps, rec.model.write_outputs()


def plant_alone_rtf(seconds: float) -> tuple[float, bool]:
    """The plant alone doing the closed loop's work: a fresh plant stepped with the inputs the closed loop gave it
    (recorded first), writing the outputs its node asked for, without nodes, codec, bus or controller. Returns
    (simulated s per wall s, whether its outputs equal the closed loop's at the end: the same work was done)."""
    from hil.runtime.runners import gc_paused
    from hil.runtime.wiring import build_plant

    rec, want = plant_inputs_of_closed_loop(seconds)
    plant, _ = build_plant("upshift")
    step = plant.step
    with gc_paused():
        t0 = time.perf_counter()
        for k, (inputs, stale, groups) in enumerate(rec):
            step(k * 1000 / 1e6, inputs, stale, groups)  # the node's time, to the bit
        wall = time.perf_counter() - t0
    return seconds / wall, plant.write_outputs() == want


def upshift_nodes(
    contract: Contract, plant_bus, tcu_bus, dt_us: int = 1000, scenario: str = "upshift"
) -> tuple[Node, Node]:
    """The plant and TCU nodes of a run (the up-shift's by default) on in-process buses, as the benchmarks use
    them."""
    from hil.runtime.wiring import build_plant, plant_node, tcu_node

    plant, sc = build_plant(scenario)
    return plant_node(contract, plant_bus, plant, dt_us, sc.scenario_id), tcu_node(contract, tcu_bus, dt_us)


@contextlib.contextmanager
def upshift_closed_loop(scenario: str = "upshift") -> Iterator[tuple[VirtualCanHub, Node, Node]]:
    """(hub, plant node, TCU node) of a run on one in-process hub, GC paused as run_virtual does."""
    from hil.can.virtual_bus import VirtualBus
    from hil.runtime.runners import gc_paused

    contract = Contract.load()
    hub = VirtualCanHub(bitrate=contract.bitrate)
    with VirtualBus(hub) as pb, VirtualBus(hub) as tb, gc_paused():
        yield (hub, *upshift_nodes(contract, pb, tb, scenario=scenario))


def run_overhead(scenario: str = "wltc", out: Path = Path("out/bench/run"), duration: float | None = None) -> dict:
    """The whole `hil run SCENARIO` in this process (the loop with its trace, the judge, report.json and the
    plots) against the bare closed loop of the same scenario over the same steps (nodes, codec, E2E, hub; no
    trace, no judge), measured in turns: whole, bare, whole, bare; the better of each is the figure (a machine whose
    speed drifts between runs favours neither)."""
    from hil.runtime.run_spec import RunSpec
    from hil.runtime.session import run_in_virtual_time

    def whole() -> tuple[float, float, float]:
        t0 = time.perf_counter()
        rep = run_in_virtual_time(RunSpec(scenario, out, plots=True, duration=duration))
        return time.perf_counter() - t0, float(rep["wall_s"] or 0.0), float(rep["duration_s"] or 0.0)

    wholes, bares = [], []
    for _ in range(2):
        wholes.append(whole())
        sim_s = wholes[0][2]  # the steps the run took (a stop_in_gear may end it early)
        bares.append(sim_s / closed_loop_rtf(sim_s, scenario))
    total, loop_with_trace, sim = min(wholes)
    bare = min(bares)
    return {
        "scenario": scenario,
        "simulated_s": sim,
        "bare_loop_s": round(bare, 2),
        "run_loop_s": round(loop_with_trace, 2),  # the run's loop: with its trace writer and input-age probe
        "whole_run_s": round(total, 2),
        "after_loop_s": round(total - loop_with_trace, 2),  # report (the trace read back, the judge) and plots
        "whole_to_bare_loop": round(total / bare, 3),
        "target_whole_to_bare_loop": 1.2,
    }


def _node_step_times(seconds: float) -> dict:
    """Wall time of each node's tick over the first `seconds` of the up-shift run (virtual time)."""
    import numpy as np

    n = int(seconds * 1000)
    times = {"plant": np.zeros(n), "tcu": np.zeros(n)}
    clock = time.perf_counter_ns
    with upshift_closed_loop() as (hub, plant, tcu):
        for k in range(n):
            hub.advance(k * 1_000_000)
            t0 = clock()
            plant.tick(k)
            t1 = clock()
            tcu.tick(k)
            times["plant"][k], times["tcu"][k] = (t1 - t0) / 1e3, (clock() - t1) / 1e3
    return {
        name: {
            "mean_us": round(float(x.mean()), 1),
            "p99_us": round(float(np.percentile(x, 99)), 1),
            "max_us": round(float(x.max()), 1),
        }
        for name, x in times.items()
    }


COMPILED_PACKAGES = ("hil", "plant", "tcu_stub", "dbc")


def is_compiled() -> bool:
    """True when the installed models are the mypyc-compiled build (setup.py)."""
    import plant.model

    return not plant.model.__file__.endswith(".py")


def copy_python_sources(dst: Path) -> Path:
    """The installed packages without their compiled modules: what `pip install` would give without a compiler."""
    import shutil

    for pkg in COMPILED_PACKAGES:
        src = Path(str(__import__(pkg).__file__)).parent
        shutil.copytree(src, dst / pkg, ignore=shutil.ignore_patterns("*.so", "__pycache__"))
    return dst


def closed_loop_rtf(seconds: float, scenario: str = "upshift") -> float:
    """Simulated seconds per wall second of a closed loop (the up-shift's by default: nodes, codec, E2E, hub; no
    trace)."""
    n = int(round(seconds * 1000))
    with upshift_closed_loop(scenario) as (hub, plant, tcu):
        t0 = time.perf_counter()
        for k in range(n):
            hub.advance(k * 1_000_000)
            plant.tick(k)
            tcu.tick(k)
        return seconds / (time.perf_counter() - t0)


def _pure_python_rtf(seconds: float) -> float:
    """The same loop from the Python sources, interpreted, in a child process: the baseline of the build."""
    import subprocess
    import sys
    import tempfile

    code = "import sys; sys.path.insert(0, sys.argv[1]); from hil.tools.bench import closed_loop_rtf; "
    code += f"print(closed_loop_rtf({seconds!r}))"
    with tempfile.TemporaryDirectory() as tmp:
        src = copy_python_sources(Path(tmp))
        r = subprocess.run([sys.executable, "-P", "-c", code, str(src)], capture_output=True, text=True, check=True)
    return float(r.stdout.strip().splitlines()[-1])


def run_bench(duration: float = 20.0, out: Path = Path("out/bench")) -> dict:
    from hil.runtime.run_spec import RunSpec
    from hil.runtime.session import run_in_virtual_time

    contract = Contract.load()
    rep = run_in_virtual_time(RunSpec("upshift", out, plots=False, duration=duration))
    compiled = is_compiled()
    loop_s = min(duration, 10.0)
    # the plant alone and the closed loop measured in turns, three rounds; each figure is its best round (the
    # least disturbed by the rest of the machine, as timeit takes its minimum), the rounds are reported too
    rounds = []
    same_work = True
    for _ in range(3):
        alone_r, same = plant_alone_rtf(loop_s)
        rounds.append((alone_r, closed_loop_rtf(loop_s)))
        same_work = same_work and same
    alone, loop = max(a for a, _ in rounds), max(b for _, b in rounds)
    pure = _pure_python_rtf(loop_s)
    return {
        "closed_loop_rtf": rep["rtf"],  # simulated seconds per wall second: the baseline is real time (1.0)
        "simulated_s": rep["duration_s"],
        "wall_s": rep["wall_s"],
        "target_rtf": 60.0,
        # the plant alone on the closed loop's inputs (the same physics, no nodes, bus or TCU), and the
        # closed loop over the same seconds against it: what the node path, the bus and the TCU cost
        "plant_alone_rtf": round(alone, 2),
        "plant_alone_same_outputs": same_work,
        "loop_to_plant_alone": round(loop / alone, 3),
        "rounds_plant_alone_loop_rtf": [[round(a, 2), round(b, 2)] for a, b in rounds],
        "target_loop_to_plant_alone": 0.75,
        "plant_idle_rtf": round(_plant_idle(min(duration, 5.0)), 2),  # every command zero: the cheapest step
        "compiled": compiled,
        # the loop without trace and report, compiled and interpreted, measured back to back
        "loop_s": loop_s,
        "loop_rtf": round(loop, 2),
        "loop_rtf_pure_python": round(pure, 2),
        "compiled_speedup": round(loop / pure, 2),
        "node_step_us": _node_step_times(min(duration, 10.0)),  # per node, model + codec + E2E + bus
        "codec": _codec_ratio(contract),
    }
