"""The plant's fault library: what can break, on which part, with which value, from when to when.

Pure data and parsing; plant/model.py applies a fault's effect. Three ways in, one representation:
- a scenario's `[[fault]]` tables: kind = "valve_stuck", target = 1, at_s = 5.0, value = 0.5, until_s = 9.0;
- `--fault KIND:TARGET@T[=VALUE]` on `hil run`/`hil plant` (T may be a window T1-T2), e.g. valve_stuck:1@5=0.5;
- the HIL_FaultCmd frame (FaultKind, FaultTarget, FaultValue), only with `--allow-fault-commands`.
The codes are the DBC's FaultKind table (dbc/values.py); HIL_Health.FaultsActive has bit (code - 1) set while a
fault of that kind is active.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from dbc.fault_text import split_fault_text
from dbc.values import FaultKind

CLUTCH = (1, 2)  # a clutch, its valve, its cylinder and its sensors; also a half-transmission's reducing valve
SUPPLY = (0,)
RAIL = (1, 2, 3, 4)  # gear actuator rails 1/3, 5/7, 2/4, 6/R
SPEED = (1, 2, 3)  # speed sensors: input shaft 1, input shaft 2, output


@dataclass(frozen=True)
class KindSpec:
    targets: tuple[int, ...]
    default: float  # the value when none is given
    unit: str
    meaning: str
    lo: float = -math.inf  # the values that mean something for this kind (checked at parse time, every way in)
    hi: float = math.inf


ANY = (-math.inf, math.inf)  # a kind whose value is not used


KINDS: dict[FaultKind, KindSpec] = {
    FaultKind.VALVE_STUCK: KindSpec(
        CLUTCH, 0.5, "-", "clutch valve spool stuck at this position (-1 drain .. +1 fill)", -1.0, 1.0
    ),
    FaultKind.VALVE_STICKY: KindSpec(CLUTCH, 20.0, "x", "clutch valve spool friction multiplied by this", 1.0, 1000.0),
    FaultKind.CYLINDER_LEAK: KindSpec(
        CLUTCH, 30.0, "x", "internal leakage of the clutch cylinder multiplied by this", 1.0, 10000.0
    ),
    FaultKind.PUMP_FAILURE: KindSpec(SUPPLY, 0.0, "-", "the pump delivers nothing"),
    FaultKind.PUMP_WEAK: KindSpec(SUPPLY, 0.3, "-", "the pump delivers this fraction of its flow", 0.0, 1.0),
    FaultKind.ACCUMULATOR_GAS_LOSS: KindSpec(
        SUPPLY, 0.05, "-", "this fraction of the accumulator's gas is left", 0.001, 1.0
    ),
    FaultKind.REDUCER_STUCK_HIGH: KindSpec(CLUTCH, 0.0, "-", "the half's reducing valve stuck open: supply pressure"),
    FaultKind.REDUCER_DRIFT: KindSpec(CLUTCH, -2.0, "bar/s", "the half's reducing valve set point drifts", -50.0, 50.0),
    FaultKind.PRESSURE_OFFSET: KindSpec(CLUTCH, 3.0, "bar", "p_Cyl sensor reads this much high", -50.0, 50.0),
    FaultKind.PRESSURE_DRIFT: KindSpec(CLUTCH, 1.0, "bar/s", "p_Cyl sensor drifts from the onset", -50.0, 50.0),
    FaultKind.PRESSURE_STUCK: KindSpec(CLUTCH, 0.0, "-", "p_Cyl sensor holds its reading at the onset"),
    FaultKind.PRESSURE_NOISE: KindSpec(CLUTCH, 2.0, "bar", "p_Cyl sensor noise of this standard deviation", 0.0, 50.0),
    FaultKind.PRESSURE_OUT_OF_RANGE: KindSpec(CLUTCH, 0.0, "-", "p_Cyl sensor reads its full scale (open circuit)"),
    FaultKind.POSITION_STUCK: KindSpec(CLUTCH, 0.0, "-", "s_C sensor holds its reading at the onset"),
    FaultKind.POSITION_LOST: KindSpec(CLUTCH, 0.0, "-", "s_C sensor reads 0 (signal lost)"),
    FaultKind.SPEED_DROPOUT: KindSpec(SPEED, 0.0, "-", "speed sensor (shaft 1, shaft 2, output) reads 0"),
    FaultKind.CLUTCH_JUDDER: KindSpec(
        CLUTCH, -0.004, "1/(rad/s)", "negative friction gradient below the judder band", -0.1, 0.0
    ),
    FaultKind.ACTUATOR_JAM: KindSpec(RAIL, 0.0, "-", "gear actuator rail jammed where it is"),
    FaultKind.SYNC_FAILURE: KindSpec(RAIL, 0.0, "-", "the rail's synchronisers give no torque (the sleeve blocks)"),
}


class FaultError(ValueError):
    """A fault given on the command line, in a scenario or by a frame that does not exist or does not fit."""


@dataclass(frozen=True)
class Fault:
    kind: FaultKind
    target: int
    at_s: float
    value: float
    until_s: float = math.inf

    @property
    def name(self) -> str:
        return f"{self.kind.name.lower()}:{self.target}"

    def __str__(self) -> str:
        window = f"{self.at_s:g}" + (f"-{self.until_s:g}" if math.isfinite(self.until_s) else "")
        return f"{self.name}@{window}={self.value:g}"


def kind_of(name: str) -> FaultKind:
    try:
        return FaultKind[name.strip().upper()]
    except KeyError:
        known = ", ".join(k.name.lower() for k in KINDS)
        raise FaultError(f"unknown fault kind {name!r} (known: {known})") from None


def make_fault(
    kind: FaultKind, target: int, at_s: float, value: float | None = None, until_s: float = math.inf
) -> Fault:
    """A checked Fault: its target must exist for its kind, its window must be a window."""
    spec = KINDS.get(kind)
    if spec is None:
        raise FaultError(f"fault kind {kind!r} has no effect in this plant")
    if target not in spec.targets:
        raise FaultError(f"{kind.name.lower()}: target {target} does not exist (allowed: {list(spec.targets)})")
    if not (math.isfinite(at_s) and at_s >= 0.0 and until_s > at_s):
        raise FaultError(f"{kind.name.lower()}: the window {at_s}..{until_s} s is not a time window")
    v = spec.default if value is None else float(value)
    if not math.isfinite(v):
        raise FaultError(f"{kind.name.lower()}: value {value!r} is not a number")
    if not spec.lo <= v <= spec.hi:
        raise FaultError(f"{kind.name.lower()}: value {v:g} {spec.unit} out of range [{spec.lo:g}, {spec.hi:g}]")
    return Fault(kind, target, float(at_s), v, float(until_s))


def parse_fault(text: str) -> Fault:
    """KIND:TARGET@T[-T2][=VALUE], e.g. valve_stuck:1@5=0.5, pump_weak:0@2-10=0.2, speed_dropout:3@4."""
    try:
        kind, target, t0, t1, value = split_fault_text(text)
        return make_fault(
            kind_of(kind), int(target), float(t0), float(value) if value else None, float(t1) if t1 else math.inf
        )
    except FaultError as exc:
        raise FaultError(f"--fault {text!r}: {exc}") from None
    except ValueError:
        raise FaultError(f"--fault {text!r}: expected KIND:TARGET@T[-T2][=VALUE], e.g. valve_stuck:1@5=0.5") from None


def from_table(entry: object, where: str) -> Fault:
    """A scenario's [[fault]] table."""
    if not isinstance(entry, dict):
        raise FaultError(f"{where}: a [[fault]] entry must be a table")
    unknown = sorted(set(entry) - {"kind", "target", "at_s", "value", "until_s"})
    if unknown or "kind" not in entry or "at_s" not in entry:
        raise FaultError(f"{where}: [[fault]] needs kind and at_s (and may have target, value, until_s); got {unknown}")
    try:
        kind = kind_of(str(entry["kind"]))
        target = int(entry.get("target", KINDS[kind].targets[0]))
        return make_fault(kind, target, float(entry["at_s"]), entry.get("value"), float(entry.get("until_s", math.inf)))
    except (TypeError, ValueError) as exc:
        raise FaultError(f"{where}: [[fault]] {entry}: {exc}") from None


def table_text() -> str:
    """The library as a table (`hil faults --list`)."""
    rows = [f"{'kind':24} {'targets':10} {'default':>8} {'range':>16} {'unit':10} meaning"]
    for k, s in KINDS.items():
        rng = f"{s.lo:g}..{s.hi:g}" if math.isfinite(s.lo) else "(not used)"
        rows.append(
            f"{k.name.lower():24} {','.join(map(str, s.targets)):10} {s.default:>8g} {rng:>16} {s.unit:10} {s.meaning}"
        )
    return "\n".join(rows)
