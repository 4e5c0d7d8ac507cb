"""Synthetic plant traces with known answers: every message of the contract at its DBC cycle time (E2E-protected
like the real nodes' frames), each signal a function of time written directly, so that the judge's KPIs and
criteria can be checked exactly against edges placed at known times.

    tr = SyntheticTrace(3.0)
    tr["Slip_K2"] = steps(500.0, (1.5, 0.0))          # 500 rpm until 1.5 s, then synchronised
    tr.write(tmp_path / "trace.log")

Frame k of a message with cycle c is at k*c (a 10 ms truth frame at 1.500 s carries the value at 1.500 s).
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import numpy as np

from hil.can.codec import Codec
from hil.can.contract import Contract

Signal = Callable[[np.ndarray], np.ndarray]
#: messages the generator does not write: the sync pair and fault commands are events, the health frame is
#: multiplexed (a synthetic trace names no scenario: analyse it with scenario="none")
SKIPPED = ("HIL_SyncStep", "HIL_SyncAck", "HIL_FaultCmd", "HIL_Health")


def steps(first: float, *edges: tuple[float, float]) -> Signal:
    """`first` until the first edge time, then each edge's value from its time on."""

    def f(t: np.ndarray) -> np.ndarray:
        out = np.full(len(t), float(first))
        for t_edge, v in edges:
            out[t >= t_edge - 1e-9] = v
        return out

    return f


def ramp(t0: float, t1: float, v0: float, v1: float) -> Signal:
    """v0 until t0, linear to v1 at t1, v1 after."""
    return lambda t: np.interp(t, [t0, t1], [v0, v1])


#: a car driving in 1st, 2nd preselected, engine running, no pedal movement: each test changes what it is about
DEFAULTS: dict[str, float] = {
    "Ignition": 1.0,
    "EngineRunning": 1.0,
    "AccelPedal": 50.0,
    "BrakePedal": 0.0,
    "v_Vehicle": 30.0,
    "n_Engine": 3000.0,
    "T_Engine": 100.0,
    "T_EngineDemand": 100.0,
    "GearEngaged1": 1.0,
    "GearEngaged2": 2.0,
    "T_C1_Cap": 200.0,
    "T_C2_Cap": 0.0,
    "T_K1": 100.0,
    "T_K2": 0.0,
    "T_C1_Target": 200.0,
    "T_C2_Target": 0.0,
    "T_Output": 1000.0,
    "GearCurrent": 1.0,
    "GearTarget": 1.0,
    "ShiftPhase": 0.0,
    "p_Supply": 50.0,
    "T_Oil": 80.0,
}


class SyntheticTrace:
    """Signals by DBC name (a constant or a function of time), written as a candump -l trace of every message."""

    def __init__(self, duration_s: float, contract: Contract | None = None) -> None:
        self.duration_s = duration_s
        self.contract = contract or Contract.load()
        self.signals: dict[str, float | Signal] = dict(DEFAULTS)
        self.gaps: dict[str, list[tuple[float, float]]] = {}  # message -> windows with no frame

    def __setitem__(self, name: str, value: float | Signal) -> None:
        known = {s.name for m in self.contract.messages.values() for s in m.signals}
        if name not in known:
            raise KeyError(f"{name} is no signal of the DBC")
        self.signals[name] = value

    def drop(self, message: str, t0: float, t1: float) -> None:
        """No frame of `message` in [t0, t1)."""
        self.gaps.setdefault(message, []).append((t0, t1))

    def _values(self, name: str, t: np.ndarray, default: float) -> np.ndarray:
        v = self.signals.get(name, default)
        return np.asarray(v(t), dtype=float) if callable(v) else np.full(len(t), float(v))

    def write(self, path: Path) -> Path:
        codec = Codec(self.contract)
        lines: list[tuple[float, int, str]] = []
        for spec in self.contract.messages.values():
            if spec.name in SKIPPED or not spec.cycle_ms:
                continue
            cyc = spec.cycle_ms / 1000.0
            t = np.arange(0, int(round(self.duration_s / cyc)) + 1) * cyc
            for t0, t1 in self.gaps.get(spec.name, []):
                t = t[(t < t0 - 1e-9) | (t >= t1 - 1e-9)]
            cols = {s.name: np.clip(self._values(s.name, t, s.initial), s.minimum, s.maximum) for s in spec.app_signals}
            for i, ti in enumerate(t):
                data = codec.encode(spec.name, {k: float(v[i]) for k, v in cols.items()})
                lines.append((round(float(ti), 6), spec.frame_id, f"{spec.frame_id:03X}#{data.hex().upper()}"))
        lines.sort()
        with open(path, "w") as f:
            f.writelines(f"({ts:.6f}) vcan0 {body}\n" for ts, _, body in lines)
        return path


def upshift_1_2() -> SyntheticTrace:
    """A 1->2 power-on up-shift with every edge at a known time (the tests' reference):

    request 1.00 s (PRESELECT), fill command 1.10 s, touch point 1.20 s (capacity 10 Nm), hand-over 1.36 s (the
    off-going clutch transmits 0: HIL_Truth2 comes every 20 ms), off-going clutch open 1.40 s, synchronised 1.50 s
    (held): prefill 0.10 s, torque phase 0.16 s, inertia phase 0.14 s, duration 0.50 s; FINISH and gear 2 claimed
    at 1.60 s. Output torque 1000 Nm before, 600 Nm after, half the gear-step line from 1.30 to 1.40 s (ratio 0.5);
    a_Vehicle = sin(2 pi t) m/s^2 (jerk known from the filter's gain); 1000 J of slip energy on K2.
    """
    tr = SyntheticTrace(2.5)
    tr["ShiftPhase"] = steps(0, (1.0, 1), (1.1, 2), (1.25, 3), (1.35, 4), (1.6, 5), (1.62, 0))
    tr["GearTarget"] = steps(1, (1.0, 2))
    tr["GearCurrent"] = steps(1, (1.6, 2))
    tr["S_CCV2"] = steps(-1.0, (1.1, 0.5))
    tr["T_C2_Cap"] = steps(0.0, (1.2, 10.0), (1.3, 150.0), (1.5, 250.0))
    tr["T_C1_Cap"] = steps(200.0, (1.4, 0.0))
    tr["T_K1"] = steps(100.0, (1.36, 0.0))
    tr["T_K2"] = steps(0.0, (1.2, 5.0), (1.36, 100.0))
    tr["T_C2_Target"] = steps(0.0, (1.1, 300.0))
    tr["Slip_K1"] = steps(0.0, (1.4, -500.0))
    tr["Slip_K2"] = steps(500.0, (1.5, 0.0))
    tr["E_Slip2"] = ramp(1.2, 1.5, 0.0, 1000.0)

    def t_out(t: np.ndarray) -> np.ndarray:
        line = np.interp(t, [1.0, 1.5], [1000.0, 600.0])
        return np.where((t >= 1.3 - 1e-9) & (t < 1.4 - 1e-9), 0.5 * line, line)

    tr["T_Output"] = t_out
    tr["a_Vehicle"] = lambda t: np.sin(2 * np.pi * t)
    return tr
