"""Real-time quality: the plant's fixed-step loop against a bare sleep loop, measured the same way.

Both loops wait for absolute deadlines t0 + k*dt (time.sleep, optional spin) and record how late each
step starts. The plant loop runs the real plant node (model + codec + E2E + health) on an in-process
bus, as `hil plant` does; with `with_tcu` a TCU node shares the process and the step. The bare loop
does nothing.
"""

from __future__ import annotations

import numpy as np

from .runners import LatenessLog, RealtimeOptions, run_realtime


class _Idle:
    stats = None

    def __init__(self) -> None:
        from .node import NodeStats

        self.stats = NodeStats()

    def tick(self, k: int) -> None:
        pass


def _summary(log: LatenessLog, period_us: float) -> dict:
    s = np.asarray(log.samples)
    return {
        "steps": int(len(s)),
        "p50_us": round(float(np.percentile(s, 50)), 1),
        "p99_us": round(float(np.percentile(s, 99)), 1),
        "max_us": round(float(s.max()), 1),
        "overruns": int(log.overruns),
        "late_over_half_period": int(np.sum(s > period_us / 2)),
    }


def run(seconds: float = 60.0, dt_us: int = 1000, spin_us: int = 0, with_tcu: bool = False) -> dict:
    from plant.model import Plant
    from tcu_stub.tcu import Tcu

    from .contract import PLANT_ECUS, TCU_ECUS, Contract
    from .node import Node
    from .virtual_bus import VirtualBus, VirtualCanHub

    n = int(seconds * 1e6 / dt_us)
    opts = RealtimeOptions(speed=1.0, spin_us=spin_us)
    bare = run_realtime(_Idle(), n, dt_us, opts, keep_samples=True)
    contract = Contract.load()
    hub = VirtualCanHub(bitrate=contract.bitrate)
    with VirtualBus(hub) as pb, VirtualBus(hub) as tb:
        plant = Node("plant", contract, PLANT_ECUS, Plant("detailed", "upshift"), pb, dt_us, scenario_id=1)
        tcu = Node("tcu", contract, TCU_ECUS, Tcu(h=dt_us / 1e6), tb, dt_us)

        class Both:
            stats = plant.stats

            @staticmethod
            def tick(k: int) -> None:
                hub.advance(k * dt_us * 1000)
                plant.tick(k)
                if with_tcu:
                    tcu.tick(k)

        loaded = run_realtime(Both(), n, dt_us, opts, keep_samples=True)
    b, p = _summary(bare, dt_us), _summary(loaded, dt_us)
    return {
        "seconds": seconds,
        "dt_us": dt_us,
        "bare_sleep_loop": b,
        "plant_and_tcu_loop" if with_tcu else "plant_loop": p,
        "p99_ratio": round(p["p99_us"] / b["p99_us"], 2) if b["p99_us"] > 0 else None,
        "target_p99_ratio": 1.5,
    }
