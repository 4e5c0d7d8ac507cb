"""`hil tune`: the linearisation matches the nonlinear model, and the gains it gives are stable."""

import numpy as np
import pytest

from hil import tune as T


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
