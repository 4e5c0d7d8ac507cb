"""Real-time quality: the plant's fixed-step loop against a bare sleep loop, measured the same way.

Both wait for absolute deadlines t0 + k*dt (time.sleep, optional spin) in one `run_realtime` schedule
and record how late each step starts. The steps alternate in blocks (`block` steps of the plant, then
`block` bare steps, ...), so both loops see the same machine: a noisy neighbour or a frequency change
during the run falls on both, not on whichever happened to run second. The plant steps run the real
plant and TCU nodes (model + codec + E2E + health) on an in-process bus, the busiest case: the up-shift
closed loop, fast-forwarded in virtual time to just before the 1->2 shift, so the measured steps start with
the fill, torque and inertia phases (`plant_only` measures the plant without a controller, drained and idle,
the cheapest step). Besides the lateness of each step's start, each step's own execution time is measured
against the period (utilisation: the headroom a lateness ratio cannot show), over all steps and over the
steps inside a shift. The plant's simulated time advances only in its own blocks.
"""

from __future__ import annotations

import numpy as np

from dbc.names import Sig
from hil.runtime.runners import RealtimeOptions, run_realtime


def _summary(samples: list[float], period_us: float) -> dict:
    s = np.asarray(samples)
    return {
        "steps": int(len(s)),
        "p50_us": round(float(np.percentile(s, 50)), 1),
        "p99_us": round(float(np.percentile(s, 99)), 1),
        "max_us": round(float(s.max()), 1),
        "overruns": int(np.sum(s > period_us)),
        "late_over_half_period": int(np.sum(s > period_us / 2)),
    }


class _Alternating:
    """One schedule, two loops: blocks of plant steps and blocks of bare (empty) steps."""

    def __init__(self, plant_tick, block: int) -> None:
        from hil.runtime.node import NodeStats

        self.stats = NodeStats()
        self.plant_tick = plant_tick
        self.block = block
        self.k_plant = 0
        self.kinds: list[bool] = []  # per step: True = a plant step

    def tick(self, k: int) -> None:
        is_plant = (k // self.block) % 2 == 0
        self.kinds.append(is_plant)
        if is_plant:
            self.plant_tick(self.k_plant)
            self.k_plant += 1


def _utilisation(exec_us: np.ndarray, period_us: float) -> dict:
    if not len(exec_us):
        return {"steps": 0}
    p99 = float(np.percentile(exec_us, 99))
    return {
        "steps": int(len(exec_us)),
        "exec_p50_us": round(float(np.percentile(exec_us, 50)), 1),
        "exec_p99_us": round(p99, 1),
        "exec_max_us": round(float(exec_us.max()), 1),
        "p99_utilisation": round(p99 / period_us, 4),
    }


def run(
    seconds: float = 60.0,
    dt_us: int = 1000,
    spin_us: int = 0,
    with_tcu: bool = True,
    block: int = 500,
    start_s: float = 4.0,
) -> dict:
    """`seconds` of wall time per loop (so twice that in all); the closed loop starts at `start_s` simulated."""
    import time

    from hil.can.contract import Contract
    from hil.can.virtual_bus import VirtualBus, VirtualCanHub
    from hil.tools.bench import upshift_nodes

    n = 2 * int(seconds * 1e6 / dt_us)
    opts = RealtimeOptions(speed=1.0, spin_us=spin_us)
    contract = Contract.load()
    hub = VirtualCanHub(bitrate=contract.bitrate)
    with VirtualBus(hub) as pb, VirtualBus(hub) as tb:
        plant, tcu = upshift_nodes(contract, pb, tb, dt_us)
        k0 = int(round(start_s * 1e6 / dt_us)) if with_tcu else 0
        for k in range(k0):  # fast-forward in virtual time to just before the first shift (requested at 4.19 s)
            hub.advance(k * dt_us * 1000)
            plant.tick(k)
            tcu.tick(k)
        exec_us: list[float] = []
        in_shift: list[bool] = []
        clock = time.perf_counter_ns

        def plant_tick(k: int) -> None:
            t0 = clock()
            hub.advance((k0 + k) * dt_us * 1000)
            plant.tick(k0 + k)
            if with_tcu:
                tcu.tick(k0 + k)
            exec_us.append((clock() - t0) / 1e3)
            in_shift.append(with_tcu and 1 <= tcu.outputs.get(Sig.ShiftPhase, 0) <= 5)

        both = _Alternating(plant_tick, block)
        log = run_realtime(both, n, dt_us, opts, keep_samples=True)
    # a step's lateness is caused by what ran before it: the first step of a block goes with the previous block
    late = np.asarray(log.samples)
    kinds = np.asarray(both.kinds)
    prev = np.roll(kinds, 1)
    prev[0] = kinds[0]
    b, p = _summary(late[~prev], dt_us), _summary(late[prev], dt_us)
    ex, sh = np.asarray(exec_us), np.asarray(in_shift, dtype=bool)
    return {
        "seconds_per_loop": seconds,
        "dt_us": dt_us,
        "block_steps": block,
        "case": f"up-shift closed loop from {start_s:.1f} s" if with_tcu else "plant alone, no controller",
        "bare_sleep_loop": b,
        "plant_and_tcu_loop" if with_tcu else "plant_loop": p,
        "plant_sim_s": [round(k0 * dt_us / 1e6, 3), round((k0 + both.k_plant) * dt_us / 1e6, 3)],
        "p99_ratio": round(p["p99_us"] / b["p99_us"], 2) if b["p99_us"] > 0 else None,
        "step_execution": _utilisation(ex, dt_us),
        "step_execution_in_shifts": _utilisation(ex[sh], dt_us),
    }


BARE_LOOP = """
import json, sys, time
sys.path.pop(0)
from hil.runtime.node import NodeStats
from hil.runtime.runners import RealtimeOptions, run_realtime
class Idle:
    def __init__(self):
        self.stats = NodeStats()
    def tick(self, k):
        pass
log = run_realtime(Idle(), int(float(sys.argv[1]) * 1000), 1000, RealtimeOptions(), keep_samples=True)
print(json.dumps(log.summary(1000.0)))
"""


def two_process(bus: str, seconds: float | None = None, out: str = "out/bench/realtime") -> dict:
    """The free-running two-process up-shift on `bus` (INTERFACE:CHANNEL) at speed 1, as a user runs it, beside a
    bare 1 ms sleep loop in a third process over the same wall time: each process's lateness (p50/p99) and step
    execution time against the period (utilisation), and the age of the TCU's inputs at its step in cycle
    times (0-1: as fresh as a bench gives them; more: a late read or a stalled sender)."""
    import json
    import subprocess
    import sys
    from pathlib import Path

    from hil.runtime.run_spec import BusSpec, RunSpec
    from hil.runtime.session import run_on_bus

    iface, _, chan = bus.partition(":")
    est = seconds or 50.0  # the up-shift runs ~43 s
    bare = subprocess.Popen([sys.executable, "-P", "-c", BARE_LOOP, str(est)], stdout=subprocess.PIPE, text=True)
    rep = run_on_bus(RunSpec("upshift", Path(out), plots=False, duration=seconds), BusSpec(iface, chan, speed=1.0))
    bare_res = json.loads(bare.communicate(timeout=est + 30)[0] or "{}")
    res: dict = {"bus": bus, "sim_s": rep["duration_s"], "acceptance": rep["acceptance"]["passed"]}
    res["bare_sleep_loop"] = bare_res
    for role in ("plant", "tcu"):
        res[role] = ((rep.get("plant_stats") if role == "plant" else rep.get("tcu_stats")) or {}).get("timing", {})
        p99 = res[role].get("lateness_us", {}).get("p99")
        b99 = bare_res.get("lateness_us", {}).get("p99")
        res[role]["p99_lateness_ratio_to_bare"] = round(p99 / b99, 2) if p99 and b99 else None
    ages = rep.get("tcu_input_ages", {})
    res["tcu_input_age_cycles"] = {
        name: _age_shares(a["edges_cycles"], a["counts"]) for name, a in ages.items() if sum(a["counts"])
    }
    res["overruns"], res["stalls"], res["timeouts"] = rep["overruns"], rep["stalls"], rep["timeouts"]
    res["rail_command_reversals"] = sum(rep.get("rail_command_reversals", {}).values())
    return res


def _age_shares(edges: list[float], counts: list[int]) -> dict:
    """{"0-0.5": share, ..., ">3": share} of the steps."""
    total = float(sum(counts))
    labels = [f"{lo:g}-{hi:g}" for lo, hi in zip([0.0, *edges[:-1]], edges)] + [f">{edges[-1]:g}"]
    return {lab: round(c / total, 4) for lab, c in zip(labels, counts)}
