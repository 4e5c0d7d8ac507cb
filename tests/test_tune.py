"""`hil tune`: the linearisation matches the nonlinear model, and the gains it gives are stable."""

import numpy as np
import pytest
from scipy.linalg import expm

from hil.tools import tune as T

pytestmark = pytest.mark.xdist_group("test_tune")  # its module fixture runs once: keep its tests on one worker


@pytest.fixture(scope="module")
def res():
    return T.tune(150.0)


def test_operating_point_is_an_equilibrium(res):
    op = res["operating_point"]
    assert 0.0014 < op["s_plate_m"] < 0.0021
    assert 2.0e5 < op["p_pa"] < 16e5
    a = res["linear_model"]["A"]
    assert a.shape == (5, 5) and np.all(np.isfinite(a))


def test_spool_poles_are_the_parameter_file_80hz_0p9():
    poles = res_poles = T.tune(150.0)["open_loop_poles"]
    w = 2 * np.pi * 80.0
    spool = [p for p in res_poles if abs(abs(p) - w) / w < 0.01]
    assert len(spool) == 2  # natural frequency 80 Hz
    assert -spool[0].real / abs(spool[0]) == pytest.approx(0.9, abs=0.01)
    assert len(poles) == 5


def test_configured_inner_loop_is_stable_where_it_runs(res):
    assert np.all(np.real(res["inner_closed_loop_poles"]) < 0)


def test_t_sigma_gains_give_good_margins(res):
    ts, m = res["t_sigma"], res["margins_t_sigma"]
    assert ts["T1_s"] > ts["T_sigma_s"] > 0
    assert ts["kp_bar_per_m"] == pytest.approx(ts["T1_s"] / (2 * ts["K_m_per_bar"] * ts["T_sigma_s"]))
    assert m["phase_margin_deg"] > 45.0
    assert res["margins_configured"]["phase_margin_deg"] > 30.0


def test_linear_model_matches_the_nonlinear_actuator_at_the_operating_point():
    """A 0.2 % valve step held for 4 ms from the operating point: the nonlinear model (explicit Euler at 1 us)
    against the linear one (matrix exponential). Tolerance 2 % of each state's change: what is left is the
    second-order terms of the small step and Euler's error (< 0.1 % at this step size)."""
    cl, op, _ = T.actuator(150.0)
    a, b, _c = T.linearise(cl, op)
    f = T.actuator_rhs(cl)
    y0 = T.operating_state(op)
    du, h, t_end = 0.002, 1e-6, 0.004
    y = y0.copy()
    for _ in range(int(round(t_end / h))):
        y = y + h * f(y, op["spool"] + du)
    aug = np.block([[a, b], [np.zeros((1, a.shape[0] + 1))]])
    dy_lin = (expm(aug * t_end) @ np.r_[np.zeros(a.shape[0]), du])[: a.shape[0]]
    dy = y - y0
    assert abs(dy[2]) > 1e2  # the pressure moved by hundreds of Pa: a real test of the p-row, not of rounding
    for i, name in enumerate(["spool", "spool rate", "pressure", "piston position", "piston velocity"]):
        assert dy[i] == pytest.approx(dy_lin[i], rel=0.02), name
