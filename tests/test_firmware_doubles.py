"""Broken firmware in the whole loop (virtual time, deterministic): each double fails the verdict with its own named
reason, and the stub, in the same scenario and conditions, passes that criterion or KPI.

A double is the stub with its outputs changed after it computed them, or with a wrong calibration: what a firmware
team's bug would do on the bus.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping

import pytest

from hil.analysis.acceptance import acceptance
from hil.analysis.shifts import FINISH, INERTIA, PREFILL, TORQUE
from hil.runtime.run_spec import RunSpec
from hil.runtime.session import run_in_virtual_time
from tcu_stub.calibration import load_tcu_params
from tcu_stub.tcu import Tcu

pytestmark = pytest.mark.slow


class Double:
    """The stub with `mutate(t, inputs, outputs)` applied to its outputs; `ignore_stale`: it never sees a timeout."""

    def __init__(self, mutate: Callable | None = None, params: dict | None = None, ignore_stale: bool = False) -> None:
        self.inner = Tcu(params=params, h=0.001)
        self.mutate = mutate
        self.ignore_stale = ignore_stale
        self.tie_until, self.tie_clutch = -1.0, 1  # tie_up's state

    def step(self, t: float, inputs: Mapping[str, float], stale: frozenset[str]) -> Mapping[str, float]:
        out = dict(self.inner.step(t, inputs, frozenset() if self.ignore_stale else stale))
        if self.mutate is not None:
            self.mutate(self, t, inputs, out)
        return out


def _off_going(out: dict) -> int:
    return 2 if int(out["GearTarget"]) % 2 else 1  # the shaft the target is not on


def tie_up(d: Double, t: float, inp: Mapping[str, float], out: dict) -> None:
    """From the torque phase of a shift on, keeps filling the off-going clutch for a second while the on-coming one
    takes the torque, and never vents a half (the stub underneath sees the clutch it opened engage and reacts:
    this firmware's bug is in its sequencing and in its monitor alike)."""
    if TORQUE <= out["ShiftPhase"] <= FINISH and t >= d.tie_until:
        d.tie_until, d.tie_clutch = t + 1.0, _off_going(out)
    if t < d.tie_until:
        out[f"S_CCV{d.tie_clutch}"] = 1.0
    out["SafetyValve1"] = out["SafetyValve2"] = 0.0


def torque_hole(d: Double, t: float, inp: Mapping[str, float], out: dict) -> None:
    """Drains the off-going clutch at the start of the fill: nothing carries the torque until the on-coming closes."""
    if PREFILL <= out["ShiftPhase"] <= INERTIA:
        out[f"S_CCV{_off_going(out)}"] = -1.0


def wrong_downshift_line(d: Double, t: float, inp: Mapping[str, float], out: dict) -> None:
    """From 6.5 s its down-shift line is 7000 rpm at any pedal (above the rev limit: a calibration error): 3->2 with
    the off-going clutch let go at once (the engine flares up to 2nd's speed under its rev limit), then 2->1 with the
    on-coming clutch closed at once instead of letting the engine flare up: 1st drags it past its limit."""
    if t >= 6.5:
        d.inner.map.dn_base, d.inner.map.dn_slope = 7000.0, 0.0
    if out["ShiftPhase"] == INERTIA and int(out["GearTarget"]) == 2:
        out["S_CCV1"] = -1.0
    if out["ShiftPhase"] == INERTIA and int(out["GearTarget"]) == 1:
        out["S_CCV1"], out["S_CCV2"] = 1.0, -1.0


def closes_at_standstill(d: Double, t: float, inp: Mapping[str, float], out: dict) -> None:
    """Fills K1 whenever the car stands on the brake with the pedal released."""
    if abs(inp.get("v_Vehicle", 0.0)) < 1.0 and inp.get("AccelPedal", 0.0) < 1.0 and inp.get("BrakePedal", 0.0) > 5:
        out["S_CCV1"] = 1.0


def _slow_params() -> dict:
    prm = load_tcu_params()
    prm["shift"] = {**prm["shift"], "torque_phase_s": 1.6, "handover_wait_s": 0.3, "inertia_target_s": 1.0}
    return prm


LOST = ("MECH_Clutch:drop@5-5.6",)  # in 2nd, after the 1->2 shift
UPSHIFT_TWO = {"shifts": ["1-2", "2-3"], "max_shift_s": 1.0, "max_prefill_s": 0.3, "min_torque_ratio": 0.2}

#: name -> (double factory, duration s, bus faults, the criterion (safety) or KPI text (acceptance) it must fail)
DOUBLES: dict[str, tuple[Callable[[], object], float, tuple[str, ...], str]] = {
    "tie-up": (lambda: Double(tie_up), 7.0, (), "safety:no_tie_up"),
    "slow shift": (lambda: Double(params=_slow_params()), 11.0, (), "kpi:duration_s"),
    "torque hole": (lambda: Double(torque_hole), 7.0, (), "kpi:min_output_torque_ratio"),
    "power-on down-shift into overspeed": (lambda: Double(wrong_downshift_line), 12.0, (), "safety:no_overspeed"),
    "clutch closed at standstill": (lambda: Double(closes_at_standstill), 4.0, (), "safety:no_engine_stall"),
    "ignores RX timeouts": (lambda: Double(ignore_stale=True), 7.0, LOST, "safety:fail_safe_on_lost_input"),
}


def _fails(rep: dict, reason: str) -> bool:
    kind, name = reason.split(":")
    if kind == "safety":
        return not rep["safety"][name]["ok"]
    return any(f": {name} " in f for f in acceptance(rep, UPSHIFT_TWO)["failures"])


@pytest.mark.parametrize("name", list(DOUBLES))
def test_each_double_fails_with_its_own_reason_and_the_stub_passes_it(tmp_path, name):
    factory, duration, bus_faults, reason = DOUBLES[name]
    bad = run_in_virtual_time(
        RunSpec("upshift", tmp_path / "double", plots=False, duration=duration, bus_faults=bus_faults),
        tcu_factory=factory,
    )
    good = run_in_virtual_time(
        RunSpec("upshift", tmp_path / "stub", plots=False, duration=duration, bus_faults=bus_faults)
    )
    assert _fails(bad, reason), (name, bad["safety"], acceptance(bad, UPSHIFT_TWO)["failures"])
    assert not bad["acceptance"]["passed"] or reason.startswith("kpi")
    assert not _fails(good, reason), (name, good["safety"], acceptance(good, UPSHIFT_TWO)["failures"])
    if not bus_faults:
        assert [k for k, c in good["safety"].items() if not c["ok"]] == []
