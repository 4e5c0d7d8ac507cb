"""The jerk low-pass (hil.analysis.filters) against scipy.signal, which it replaces at run time."""

import numpy as np
import pytest
from scipy import signal

from hil.analysis.filters import butter2_lowpass, filtfilt2


@pytest.mark.parametrize("wn", [0.01, 0.1, 0.5, 0.99])
def test_coefficients_are_scipys(wn):
    b, a = signal.butter(2, wn)
    got_b, got_a = butter2_lowpass(wn)
    assert np.allclose(got_b, b, rtol=1e-12, atol=1e-15) and np.allclose(got_a, a, rtol=1e-12, atol=1e-15)


def test_zero_phase_filtering_is_scipys():
    rng = np.random.default_rng(5)
    t = np.arange(0.0, 20.0, 0.01)
    x = np.sin(2 * np.pi * 0.7 * t) + 0.3 * rng.standard_normal(len(t)) + np.where(t > 9.0, 2.0, 0.0)
    b, a = butter2_lowpass(0.1)
    assert np.allclose(filtfilt2(b, a, x), signal.filtfilt(*signal.butter(2, 0.1), x), rtol=1e-10, atol=1e-12)


def test_a_constant_passes_unchanged_and_a_short_signal_is_refused():
    b, a = butter2_lowpass(0.2)
    assert np.allclose(filtfilt2(b, a, np.full(50, 3.5)), 3.5, atol=1e-12)
    with pytest.raises(ValueError):
        filtfilt2(b, a, np.zeros(9))
