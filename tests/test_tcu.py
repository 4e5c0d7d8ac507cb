"""The TCU stub's pieces on their own: the PI, the clutch controller's phases, the shift map's hysteresis.

The closed loop tests (test_closed_loop.py, test_judge.py) judge the stub from the plant's side; these pin
down each piece against its definition, with inputs written by hand.
"""

from __future__ import annotations

import pytest

from tcu_stub.calibration import calibration, load_tcu_params
from tcu_stub.clutch_control import PI, ClutchController, Phase
from tcu_stub.shift_strategy import ShiftMap

pytestmark = pytest.mark.xdist_group("test_tcu")  # its module fixture runs once: keep its tests on one worker

H = 0.001


@pytest.fixture(scope="module")
def prm():
    return load_tcu_params()


def test_pi_is_proportional_plus_integral_inside_its_limits():
    pi = PI(kp=2.0, ki=10.0, lo=-1.0, hi=1.0)
    assert pi.update(0.1, H) == pytest.approx(2.0 * 0.1 + 10.0 * 0.1 * H)
    for _ in range(99):
        u = pi.update(0.1, H)
    assert u == pytest.approx(0.2 + 10.0 * 0.1 * 100 * H)  # the integral of 100 steps


def test_pi_does_not_wind_up_in_saturation_and_leaves_it_at_once():
    pi = PI(kp=1.0, ki=100.0, lo=-1.0, hi=1.0)
    for _ in range(5000):  # a large error for 5 s: the output sits at its limit ...
        assert pi.update(5.0, H) == 1.0
    assert pi.i < 1.0 + 100.0 * 5.0 * H  # ... and the integrator stopped at the limit instead of growing to 2500
    assert pi.update(-1.5, H) < 1.0  # the error reverses: the output leaves saturation on the next step


def test_prefill_fills_fast_then_holds_and_hands_over_bumplessly(prm):
    cc = ClutchController(calibration(prm))
    cc.request_prefill(0.0)
    assert cc.phase is Phase.PREFILL
    far = cc.s_touch - 2 * cc.fast_margin
    assert cc.update(0.001, H, 100.0, 0.0, far) > 0.0 and cc.p_set == cc.p_fill  # fast fill far from touch
    near = cc.s_touch - cc.fast_margin / 2
    cc.update(0.002, H, 100.0, 1.0, near)
    assert cc.p_set == cc.p_hold  # slow final approach just above the touch pressure
    p_last, t = cc.p_hold, 0.002
    # the plate comes to rest on the lining at the hold pressure: the fill ends there (the kiss point)
    while cc.phase is Phase.PREFILL and t < 0.1:
        t += H
        cc.update(t, H, 100.0, p_last, cc.s_touch)
    assert cc.phase is Phase.ACTIVE and cc.ready and cc.fill_rest == cc.s_touch
    # rest detected after rest_time_s once the filtered plate speed (4 ms) has decayed from the jump
    assert t - 0.002 <= prm["prefill"]["rest_time_s"] + 0.03
    # bumpless: the outer integrator started at the last pre-fill pressure, then integrated this one step
    start = max(p_last, cc.p_touch)
    assert cc.outer.i == pytest.approx(start + cc.outer.ki * (cc.s_set - cc.s_touch) * H)


def test_prefill_ends_on_its_timeout_when_the_touch_point_is_never_seen(prm):
    cc = ClutchController(calibration(prm))
    cc.request_prefill(0.0)
    t = 0.0
    while cc.phase is Phase.PREFILL and t < 1.0:
        t += H
        cc.update(t, H, 100.0, 0.5, 0.0)  # the position never moves
    assert cc.phase is Phase.ACTIVE
    assert t == pytest.approx(prm["prefill"]["timeout_s"], abs=2 * H)


def test_emptying_ends_at_low_pressure_or_on_its_timeout_and_resets_the_integrator(prm):
    cc = ClutchController(calibration(prm))
    cc.request_prefill(0.0)
    cc.update(0.001, H, 100.0, 3.0, cc.s_touch)
    cc.request_open(0.002)
    assert cc.phase is Phase.EMPTYING
    assert cc.update(0.003, H, 0.0, 3.0, cc.s_touch) < 0.0  # drains towards p_set = 0
    cc.update(0.004, H, 0.0, cc.p_empty / 2, 0.0)
    assert cc.phase is Phase.OPEN and cc.inner.i == 0.0 and cc.command == 0.0  # anti-windup: S_CCV back to 0
    cc2 = ClutchController(calibration(prm))
    cc2.request_prefill(0.0)
    cc2.update(0.001, H, 100.0, 3.0, cc2.s_touch)
    cc2.request_open(0.0)
    t = 0.0
    while cc2.phase is Phase.EMPTYING and t < 1.0:
        t += H
        cc2.update(t, H, 0.0, 5.0, cc2.s_touch)  # the pressure never falls
    assert cc2.phase is Phase.OPEN and t == pytest.approx(prm["emptying"]["timeout_s"], abs=2 * H)


def test_shift_map_has_hysteresis_and_a_minimum_time_in_gear(prm):
    sm = ShiftMap(calibration(prm))
    sh = prm["shift"]
    pedal = 0.5
    up_rpm = sh["up_rpm_base"] + sh["up_rpm_slope"] * pedal
    dn_rpm = sh["down_rpm_base"] + sh["down_rpm_slope"] * pedal
    assert dn_rpm < up_rpm  # the hysteresis band
    n_out = lambda gear, rpm: rpm / sm.ratios[gear]  # noqa: E731  output speed that puts the engine at rpm
    assert sm.desired("3", n_out("3", up_rpm + 50), pedal, 5.0) == "4"
    assert sm.desired("3", n_out("3", up_rpm + 50), pedal, 0.5) == "3"  # too soon after the last shift
    mid = (up_rpm + dn_rpm) / 2
    assert sm.desired("3", n_out("3", mid), pedal, 5.0) == "3"  # inside the band: stay
    assert sm.desired("3", n_out("3", dn_rpm - 50), pedal, 5.0) == "2"
    assert sm.desired("1", n_out("1", 100.0), pedal, 5.0) == "1"  # no gear below 1st
    assert sm.desired("7", n_out("7", up_rpm + 500), pedal, 5.0) == "7"  # none above 7th
