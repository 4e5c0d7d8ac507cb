"""HIL_FaultCmd: fault injection by test automation while a plant runs on a bus.

Refused (and counted in HIL_Health.FaultCmdRejected) unless the plant was started with
`--allow-fault-commands`: anyone who can send on the bus could otherwise make the plant's valves stick.
An accepted frame passes the same E2E check as every other frame (CRC, counter), names a kind of the DBC's
FaultKind table and a target that kind has (plant/faults.py); SET starts the fault at once, CLEAR ends that
kind on that target, CLEAR_ALL ends every fault.
"""

from __future__ import annotations

import math

from dbc.names import Msg, Sig
from dbc.values import FaultAction, FaultKind
from hil.can.bus_faults import BusFaultInjector
from hil.can.codec import Codec, Reject
from hil.can.contract import Contract
from plant.faults import FaultError, make_fault

MESSAGE = Msg.HIL_FaultCmd


class FaultCommands:
    def __init__(self, contract: Contract, codec: Codec, plant, allowed: bool) -> None:
        spec = contract.messages.get(MESSAGE)
        self.frame_id = spec.frame_id if spec is not None else None
        self.codec = codec
        self.plant = plant
        self.allowed = allowed
        self.accepted = 0
        self.rejected = 0
        self.log: list[tuple[float, str]] = []  # (plant time, what was done or why it was refused)
        self.bus_faults: BusFaultInjector | None = None  # the node's BusFaultInjector, for its count in the FAULTS page

    def handle(self, data: bytes) -> None:
        t = float(getattr(self.plant, "t", 0.0))
        if not self.allowed:
            self._refuse(t, "fault commands are not allowed (start the plant with --allow-fault-commands)")
            return
        if self.frame_id is None:  # a DBC without HIL_FaultCmd: nothing can arrive here
            return
        _, result = self.codec.decode(self.frame_id, data)
        if isinstance(result, Reject):
            self._refuse(t, f"rejected frame: {result.value}")
            return
        try:
            action = FaultAction(int(result[Sig.FaultAction]))
            if action is FaultAction.CLEAR_ALL:
                self.plant.clear_faults()
                what = "cleared all faults"
            else:
                kind = FaultKind(int(result[Sig.FaultKind]))
                target = int(result[Sig.FaultTarget])
                if action is FaultAction.CLEAR:
                    n = self.plant.clear_faults(int(kind), target)
                    what = f"cleared {n} x {kind.name.lower()}:{target}"
                else:
                    fault = make_fault(kind, target, t, float(result[Sig.FaultValue]), math.inf)
                    self.plant.inject(fault)
                    what = f"set {fault}"
        except (ValueError, FaultError) as exc:
            self._refuse(t, f"refused: {exc}")
            return
        self.accepted += 1
        self.log.append((t, what))

    def _refuse(self, t: float, why: str) -> None:
        self.rejected += 1
        if len(self.log) < 1000:
            self.log.append((t, why))

    def health(self) -> dict[str, float]:
        """HIL_Health page FAULTS."""
        return {
            Sig.FaultsActive: float(getattr(self.plant, "fault_mask", 0)),
            Sig.FaultCmdAccepted: float(min(self.accepted, 255)),
            Sig.FaultCmdRejected: float(min(self.rejected, 255)),
            Sig.BusFaultFrames: float(min(self.bus_faults.changed, 255)) if self.bus_faults is not None else 0.0,
        }
