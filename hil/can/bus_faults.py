"""Faults on the bus between the nodes: drop, delay, repeat or corrupt a message's frames, or freeze a signal in
them, for a time window. Applied in the plant's node, so they work alike in virtual time and on a real bus:
- a message the plant sends (MECH_*, ECM_*, ESC_*) is changed before it goes on the bus: the trace shows what
  was delivered, the fault log what the plant sent;
- a message the plant receives (TCU_*) is changed between the bus and the plant: the trace shows what the TCU
  sent, the fault log what the plant was given.
`--bus-fault MESSAGE:ACTION@T1-T2[=VALUE]`, e.g. TCU_ClutchCmd:drop@5-5.5, MECH_Clutch:delay@5-6=20 (ms),
TCU_GearCmd:freeze@5-8=S_GA1; or `[[bus_fault]]` tables (message, action, at_s, until_s, value) in a scenario.
"""

from __future__ import annotations

import csv
import math
from dataclasses import dataclass
from pathlib import Path

from dbc.fault_text import split_fault_text  # the one grammar of fault texts (the plant's --fault too)

ACTIONS = {
    "drop": "the frames are lost",
    "delay": "the frames arrive VALUE ms late",
    "repeat": "each frame arrives twice (the copy has the same counter)",
    "corrupt_crc": "the CRC byte is inverted",
    "corrupt_counter": "the alive counter jumps by 8",
    "wrong_dlc": "the frames lose their last byte",
    "freeze": "signal VALUE keeps the value it had at the onset (CRC and counter stay valid)",
}


class BusFaultError(ValueError):
    """A bus fault that names an unknown message, action or signal, or no time window."""


@dataclass(frozen=True)
class BusFault:
    message: str
    action: str
    at_s: float
    until_s: float
    value: str = ""  # delay in ms, or the signal to freeze

    def active(self, t: float) -> bool:
        return self.at_s <= t < self.until_s

    def __str__(self) -> str:
        return f"{self.message}:{self.action}@{self.at_s:g}-{self.until_s:g}" + (f"={self.value}" if self.value else "")


def make_bus_fault(message: str, action: str, at_s: float, until_s: float, value: str = "") -> BusFault:
    if action not in ACTIONS:
        raise BusFaultError(f"bus fault action {action!r} unknown (known: {', '.join(ACTIONS)})")
    if not (math.isfinite(at_s) and at_s >= 0.0 and until_s > at_s):
        raise BusFaultError(f"bus fault {message}:{action}: {at_s}..{until_s} s is not a time window")
    if action == "delay":
        try:
            if not float(value) > 0:
                raise ValueError
        except ValueError:
            raise BusFaultError(f"bus fault {message}:delay needs a delay in ms (=VALUE > 0)") from None
    if action == "freeze" and not value:
        raise BusFaultError(f"bus fault {message}:freeze needs the signal to freeze (=SIGNAL)")
    return BusFault(message, action, float(at_s), float(until_s), str(value))


def parse_bus_fault(text: str) -> BusFault:
    """MESSAGE:ACTION@T1-T2[=VALUE]."""
    try:
        message, action, t0, t1, value = split_fault_text(text)
        if not t1:
            raise ValueError(text)
        return make_bus_fault(message, action, float(t0), float(t1), value)
    except BusFaultError as exc:
        raise BusFaultError(f"--bus-fault {text!r}: {exc}") from None
    except ValueError:
        raise BusFaultError(
            f"--bus-fault {text!r}: expected MESSAGE:ACTION@T1-T2[=VALUE], e.g. TCU_ClutchCmd:drop@5-5.5"
        ) from None


class BusFaultInjector:
    """The plant node's bus faults: frames in and out changed during their windows, and a log of each."""

    def __init__(self, contract, faults: list[BusFault], sent: set[str], received: set[str]) -> None:
        by_id: dict[int, list[BusFault]] = {}
        for f in faults:
            spec = contract.messages.get(f.message)
            if spec is None:
                raise BusFaultError(f"bus fault {f}: no message {f.message!r} in {contract.path}")
            if f.message not in sent and f.message not in received:
                raise BusFaultError(f"bus fault {f}: {f.message} is neither sent nor received by the plant")
            if f.action == "freeze" and f.value not in {s.name for s in spec.app_signals}:
                raise BusFaultError(f"bus fault {f}: {f.message} has no signal {f.value!r}")
            by_id.setdefault(spec.frame_id, []).append(f)
        self.by_id = by_id
        self.frozen: dict[tuple[str, str], float] = {}
        self.freezes = [f for f in faults if f.action == "freeze"]
        self.changed = 0  # frames dropped, delayed, repeated or corrupted
        self.log: list[tuple[float, str, str, str, str, str]] = []

    def frame(self, frame_id: int, data: bytes, t: float, direction: str, name: str) -> list[tuple[float, bytes]]:
        """What becomes of one frame: [(delay s, data), ...] (empty: dropped)."""
        for f in self.by_id.get(frame_id, ()):
            if not f.active(t) or f.action == "freeze":
                continue
            out: list[tuple[float, bytes]]
            if f.action == "drop":
                out = []
            elif f.action == "delay":
                out = [(float(f.value) / 1000.0, data)]
            elif f.action == "repeat":
                out = [(0.0, data), (0.0, data)]
            elif f.action == "corrupt_crc":
                out = [(0.0, bytes([data[0] ^ 0xFF]) + data[1:])]
            elif f.action == "corrupt_counter":
                out = [(0.0, data[:1] + bytes([data[1] ^ 0x08]) + data[2:])]
            else:  # wrong_dlc
                out = [(0.0, data[:-1])]
            self.changed += 1
            if len(self.log) < 200_000:
                delivered = " ".join(d.hex().upper() for _, d in out)
                self.log.append((t, direction, name, f.action, data.hex().upper(), delivered))
            return out
        return [(0.0, data)]

    def freeze(self, name: str, values: dict[str, float], t: float) -> dict[str, float]:
        """The values of a message with its frozen signals held (a copy, only while a freeze is active)."""
        out = values
        for f in self.freezes:
            if f.message != name:
                continue
            key = (name, f.value)
            if f.active(t):
                if key not in self.frozen:
                    self.frozen[key] = values[f.value]
                if out is values:
                    out = dict(values)
                out[f.value] = self.frozen[key]
            else:
                self.frozen.pop(key, None)
        return out

    def write_log(self, path: Path) -> None:
        with open(path, "w", newline="") as fh:
            w = csv.writer(fh)
            w.writerow(["t_s", "direction", "message", "action", "sent", "delivered"])
            w.writerows((round(t, 6), *rest) for t, *rest in self.log)
