"""A bench's timing in virtual time, reproducible from a seed: what the free-running two-process loop does to the
frames between the plant and the TCU, bit for bit the same for the same seed.

On a bench the plant and the ECU run on two clocks. A frame reaches the other node's task 0 to one of its cycles
after it was on the bus (the receiver's task runs at its own phase, the driver queues it), and the ECU's tasks
drift against the plant's (crystals differ by 10-200 ppm), so that phase sweeps slowly over the whole cycle.
`BusJitter` gives the virtual hub (`VirtualCanHub.jitter`) a delay for each delivery:
- a random latency, uniform in 0..`latency` x the message's DBC cycle time, to each receiver but the sender;
- for the frames the TCU receives, a phase that starts at a random point of the TCU's task period and drifts
  by `drift_ppm` (random in +-200 ppm by default): the age of the TCU's inputs at its read sweeps the whole
  task period over a run, instead of staying where a phase-locked loop keeps it.
Per receiver and ID the order is kept (a CAN controller does not reorder one ID's frames). The trace records
the bus (the time the frame was on the wire), the receivers see it later.

`--jitter SEED` on `hil run --bus virtual` (or `jitter = SEED` in a scenario's table `[timing]`; a campaign's
`seeds` with `jitter = true`).
"""

from __future__ import annotations

import random
from dataclasses import dataclass

from hil.can.contract import Contract

MAX_DRIFT_PPM = 200.0


@dataclass(frozen=True)
class JitterSpec:
    seed: int
    latency: float = 1.0  # the random latency's maximum, in cycle times of the frame's message
    drift_ppm: float | None = None  # the TCU's clock against the plant's; None: random in +-MAX_DRIFT_PPM
    phase: bool = True  # the TCU's read phase (random start, drifting); False: the random latency alone

    def describe(self, jitter: BusJitter | None = None) -> dict:
        out = {"seed": self.seed, "latency_cycles": self.latency, "phase": self.phase}
        if jitter is not None:
            out.update(drift_ppm=round(jitter.drift * 1e6, 3), phase0_us=round(jitter.phase0_ns / 1000.0, 3))
        return out


class BusJitter:
    """Delays for the hub's deliveries (see the module). `tcu` is the TCU's endpoint on the hub."""

    def __init__(self, spec: JitterSpec, contract: Contract, tcu: object, task_ns: int = 2_000_000) -> None:
        self.spec = spec
        self.rng = random.Random(spec.seed)
        self.cycle_ns = {m.frame_id: m.cycle_ms * 1_000_000 for m in contract.messages.values() if m.cycle_ms}
        self.tcu = tcu
        self.task_ns = task_ns
        drift = spec.drift_ppm if spec.drift_ppm is not None else self.rng.uniform(-MAX_DRIFT_PPM, MAX_DRIFT_PPM)
        self.drift = drift * 1e-6
        self.phase0_ns = self.rng.uniform(0.0, task_ns) if spec.phase else 0.0
        self.delays = 0
        self.max_delay_ns = 0

    def delay_ns(self, frame_id: int, receiver: object, sender: object, t_ns: int) -> int:
        d = self.rng.random() * self.spec.latency * self.cycle_ns.get(frame_id, 0)
        if self.spec.phase and receiver is self.tcu:
            d += (self.phase0_ns + self.drift * t_ns) % self.task_ns
        out = int(d)
        self.delays += 1
        if out > self.max_delay_ns:
            self.max_delay_ns = out
        return out


def parse_jitter(text: str) -> JitterSpec:
    """SEED[,latency=X][,drift=PPM][,phase=0|1], e.g. 7 or 7,drift=-150."""
    head, *opts = [p.strip() for p in str(text).split(",")]
    try:
        kw: dict = {"seed": int(head)}
        for o in opts:
            key, _, value = o.partition("=")
            if key == "latency":
                kw["latency"] = float(value)
                if not 0.0 <= kw["latency"] <= 5.0:
                    raise ValueError
            elif key == "drift":
                kw["drift_ppm"] = float(value)
                if abs(kw["drift_ppm"]) > 10_000:
                    raise ValueError
            elif key == "phase":
                kw["phase"] = value not in ("0", "false", "off")
            else:
                raise ValueError
    except ValueError:
        raise ValueError(f"--jitter {text!r}: expected SEED[,latency=0..5][,drift=PPM][,phase=0|1], e.g. 7") from None
    return JitterSpec(**kw)
