"""`hil bench tcu`: the TCU's cost per bus step in-process, the C reference TCU (a vECU library behind
FirmwareNode) against the Python stub (a Model behind a Node), in the same run on the same up-shift.

Each round runs the first `seconds` of the up-shift closed loop once with each TCU (alternating, so that a machine
getting busier or quieter affects both alike) and times only the TCU's tick: receiving the bus's frames, the task
when it is due (every 2nd step), sending. Both ticks include their frame handling: the stub's Node decodes and
encodes signals for it; the C firmware unpacks, checks and packs its own frames.
"""

from __future__ import annotations

import statistics
import time

from hil.can.contract import Contract
from hil.can.virtual_bus import VirtualBus, VirtualCanHub
from hil.runtime.firmware_node import FirmwareNode
from hil.runtime.runners import gc_paused
from hil.runtime.wiring import build_plant, plant_node, tcu_node


def _tcu_tick_ns(seconds: float, library=None) -> tuple[list[int], dict]:
    contract = Contract.load()
    hub = VirtualCanHub(bitrate=contract.bitrate)
    n = int(seconds * 1000)
    ticks = [0] * n
    clock = time.perf_counter_ns
    with VirtualBus(hub) as pb, VirtualBus(hub) as tb, gc_paused():
        plant, sc = build_plant("upshift")
        pn = plant_node(contract, pb, plant, 1000, sc.scenario_id)
        tn = FirmwareNode("tcu", library, tb) if library is not None else tcu_node(contract, tb)
        for k in range(n):
            hub.advance(k * 1_000_000)
            pn.tick(k)
            t0 = clock()
            tn.tick(k)
            ticks[k] = clock() - t0
        gear = int(pn.outputs.get("GearEngaged1", 0)), int(pn.outputs.get("GearEngaged2", 0))
    return ticks, {"gears_engaged_at_end": gear}


def run(seconds: float = 10.0, rounds: int = 3) -> dict:
    from hil.tools.firmware_build import build_firmware

    lib = build_firmware().library
    per: dict[str, list[float]] = {"stub": [], "c": []}
    task: dict[str, list[float]] = {"stub": [], "c": []}
    ends = {}
    for _ in range(rounds):
        for name, library in (("stub", None), ("c", lib)):
            ticks, end = _tcu_tick_ns(seconds, library)
            per[name].append(sum(ticks) / len(ticks) / 1e3)
            task[name].append(statistics.fmean(ticks[0::2]) / 1e3)  # the steps on which the 2 ms task runs
            ends[name] = end
    med = {name: statistics.median(v) for name, v in per.items()}
    return {
        "seconds_per_round": seconds,
        "rounds": rounds,
        "tcu_tick_us": {name: round(v, 2) for name, v in med.items()},
        "tcu_task_step_us": {name: round(statistics.median(v), 2) for name, v in task.items()},
        "per_round_us": {name: [round(x, 2) for x in v] for name, v in per.items()},
        "stub_to_c": round(med["stub"] / med["c"], 2),
        "end_state": ends,
    }
