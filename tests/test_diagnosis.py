"""The TCU stub's monitors (tcu_stub/diagnosis.py): each fires on its fault's signature, written here as the
signals the TCU would receive, after its debounce and not before; none fires on a healthy half; and the whole stub
makes no diagnosis on the nominal up-shift, launch and cruise."""

from __future__ import annotations

from dataclasses import replace

import pytest

from dbc.values import TcuFault as Fault
from hil.analysis.safety import diagnosis as trace_diagnosis
from hil.runtime.run_spec import RunSpec
from hil.runtime.session import run_in_virtual_time
from tcu_stub.calibration import calibration, load_tcu_params
from tcu_stub.clutch_control import ClutchController, Phase
from tcu_stub.diagnosis import Diagnosis, HalfInputs

H = 0.01  # the monitors' task period ([diagnosis] period_s)
PRM = load_tcu_params()
CAL = PRM["diagnosis"]
S_TOUCH = float(PRM["clutch_characteristic"]["touch_point_m"])
P_TOUCH = float(PRM["clutch_characteristic"]["touch_pressure_bar"])
#: a healthy half in gear: clutch open and drained, 16 bar reduced, shaft at its gear's speed
HEALTHY = HalfInputs(
    p_cyl=0.0, s_c=S_TOUCH - 0.0005, p_red=16.0, n_shaft=2000.0, gear_engaged=True, n_shaft_expected=2000.0
)


class Case:
    """One monitor's signature: the clutch's phase and set point, half 0's inputs and the car's."""

    def __init__(self, fault, hold_s, phase=Phase.OPEN, p_set=0.0, target=0.0, half=HEALTHY, **car) -> None:
        self.fault, self.hold_s = fault, hold_s
        self.phase, self.p_set, self.target, self.half = phase, p_set, target, half
        self.car = {"p_supply": 50.0, "v_kmh": 40.0, "n_output": 1000.0, "rails": (False,) * 4, "rail_mm": (0.0,) * 4}
        self.car.update(car)


CASES = {
    "clutch engages while told open": Case(
        Fault.VALVE_K1, CAL["uncommanded_s"], half=replace(HEALTHY, p_cyl=8.0, s_c=S_TOUCH + 0.0003)
    ),
    "active clutch without pressure": Case(
        Fault.VALVE_K1, CAL["no_pressure_s"], Phase.ACTIVE, 10.0, 100.0, replace(HEALTHY, p_cyl=1.0, s_c=S_TOUCH)
    ),
    "active clutch over its set point": Case(
        Fault.VALVE_K1, CAL["over_pressure_s"], Phase.ACTIVE, 4.0, 100.0, replace(HEALTHY, p_cyl=12.0, s_c=S_TOUCH)
    ),
    "pressure above the reduced line": Case(Fault.PRESSURE_K1, CAL["sensor_s"], half=replace(HEALTHY, p_cyl=22.0)),
    "pressure on an open clutch": Case(Fault.PRESSURE_K1, CAL["open_pressure_s"], half=replace(HEALTHY, p_cyl=4.0)),
    "position lost under clamp pressure": Case(
        Fault.POSITION_K1, CAL["sensor_s"], Phase.ACTIVE, 10.0, 100.0, replace(HEALTHY, p_cyl=10.0, s_c=0.0)
    ),
    "reducing valve off its band": Case(Fault.REDUCER_K1, CAL["reducer_s"], half=replace(HEALTHY, p_red=8.0)),
    "shaft speed sensor reads zero in gear": Case(
        Fault.SPEED_SHAFT1, CAL["speed_s"], half=replace(HEALTHY, n_shaft=0.0)
    ),
    "output speed zero while the car moves": Case(Fault.SPEED_OUTPUT, CAL["speed_s"], n_output=0.0),
    "supply low": Case(Fault.SUPPLY_LOW, CAL["supply_s"], p_supply=30.0),
    "rail driven and not moving": Case(Fault.RAIL1, CAL["rail_s"], rails=(True, False, False, False)),
}


def _run(case: Case, seconds: float, healthy_first: bool = True) -> tuple[Diagnosis, float | None]:
    """Steps the monitors on the case's signals (after 1 s of a healthy supply, which arms the supply monitors);
    returns the diagnosis and when the case's fault was confirmed (s after the signature began)."""
    d = Diagnosis(calibration(PRM))
    clutches = (ClutchController(calibration(PRM)), ClutchController(calibration(PRM)))
    for c in clutches:
        c.s_touch, c.p_touch = S_TOUCH, P_TOUCH
    t_hit = None
    n_pre = int(round(1.0 / H)) if healthy_first else 0
    for k in range(n_pre + int(round(seconds / H))):
        sig = k >= n_pre
        c0 = clutches[0]
        c0.phase = case.phase if sig else Phase.OPEN
        c0.p_set, c0.target_nm = (case.p_set, case.target) if sig else (0.0, 0.0)
        half = case.half if sig else HEALTHY
        car = case.car if sig else Case(None, 0.0).car
        d.update(
            H, clutches, (half, HEALTHY), car["p_supply"], car["v_kmh"], car["n_output"], car["rails"], car["rail_mm"]
        )
        if sig and t_hit is None and case.fault in d.confirmed:
            t_hit = (k - n_pre + 1) * H
    return d, t_hit


@pytest.mark.parametrize("name", list(CASES))
def test_each_monitor_confirms_its_fault_after_its_debounce(name):
    case = CASES[name]
    d, t_hit = _run(case, case.hold_s + 0.5)
    assert t_hit is not None, (name, d.confirmed)
    assert t_hit == pytest.approx(case.hold_s, abs=H + 1e-9)  # not before its debounce, and at once after it
    # (a sensor that steps while the other stays put may trip their cross-check too: the case's fault is among them)
    assert case.fault in d.confirmed


def test_a_signature_shorter_than_its_debounce_is_not_a_fault():
    for name, case in CASES.items():
        d, t_hit = _run(case, max(case.hold_s - 2 * H, 0.0))
        assert t_hit is None and case.fault not in d.confirmed, name


def test_stuck_sensors_are_seen_against_the_other_sensor():
    """A position reading that stays put while the pressure rises through several bar, and a pressure reading
    that stays put while the plate travels into the cushion: both confirmed without a debounce."""
    for fault, vary in ((Fault.POSITION_K1, "p_cyl"), (Fault.PRESSURE_K1, "s_c")):
        d = Diagnosis(calibration(PRM))
        clutches = (ClutchController(calibration(PRM)), ClutchController(calibration(PRM)))
        clutches[0].phase = Phase.ACTIVE
        for k in range(50):
            x = HEALTHY
            if vary == "p_cyl":
                x = replace(x, s_c=S_TOUCH + 0.0001, p_cyl=3.0 + 0.2 * k)
            else:
                x = replace(x, p_cyl=5.0, s_c=S_TOUCH + 0.00002 * k)
            clutches[0].p_set = x.p_cyl  # as asked: no valve fault
            d.update(H, clutches, (x, HEALTHY), 50.0, 40.0, 1000.0, (False,) * 4)
        assert fault in d.confirmed, (fault, d.confirmed)


def test_a_healthy_half_gives_no_diagnosis():
    d, _ = _run(Case(None, 0.0), 5.0)
    assert d.confirmed == []


@pytest.mark.slow
@pytest.mark.parametrize("scenario, duration", [("cruise5", 30.0)])  # up-shift, launch: tests/test_jitter.py
def test_the_stub_diagnoses_nothing_on_a_nominal_drive(tmp_path, scenario, duration):
    rep = run_in_virtual_time(RunSpec(scenario, tmp_path, plots=False, duration=duration))
    from hil.can.contract import Contract
    from hil.traces.reader import decode_trace, read_candump

    dec = decode_trace(Contract.load(), read_candump(tmp_path / "trace.log"))
    assert trace_diagnosis(dec, 0.0)["detected"] is False, trace_diagnosis(dec, 0.0)
    assert rep["acceptance"]["passed"], rep["acceptance"]
