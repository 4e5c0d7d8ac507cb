"""The driveline's torsional springs: the shuffle mode against the analytic chain, and that it shows in a run."""

from __future__ import annotations

import math

import numpy as np
import pytest

from plant.driveline import OUT, S1, E, P, W
from plant.model import Plant


def _ring(gear: str, seconds: float = 8.0) -> tuple[Plant, np.ndarray]:
    """Gear engaged, its clutch locked, the car rolling at 36 km/h, the engine off: let a half-shaft twist ring."""
    pl = Plant("detailed", "idle")
    i = pl.ratio[gear]
    gl, kl = pl.gear_links[0], pl.k_links[0]
    gl.rigid, gl.ratio = True, i
    kl.capacity, kl.stuck = 1e5, True
    v = 10.0 / pl.vehicle.r
    pl.driveline.w = [v * i, v * i, 0.0, v, v, v * i]
    pl.twist_hs = 0.01
    h = pl.h
    twist = []
    for k in range(int(seconds / h)):
        pl._mechanics(k * h, h, False, 1000.0)
        twist.append(pl.twist_hs)
    return pl, np.asarray(twist)


def _peak_hz(x: np.ndarray, h: float) -> float:
    """The strongest frequency above 1 Hz (the car slows: the twist's mean drifts with the drag it carries)."""
    t = np.arange(len(x)) * h
    x = (x - np.polyval(np.polyfit(t, x, 2), t)) * np.hanning(len(x))
    n = 16 * len(x)  # zero-padded: the peak to a few hundredths of a hertz
    spec, freq = np.abs(np.fft.rfft(x, n)), np.fft.rfftfreq(n, h)
    spec[freq < 1.0] = 0.0
    return float(freq[np.argmax(spec)])


def _chain_hz(pl: Plant, i: float) -> tuple[float, float]:
    """Lowest oscillating mode of primary -DMF- (secondary, shaft, output) -half-shaft- vehicle, at the wheels,
    with the springs' damping (the damped frequency, from the linear state matrix); and the undamped
    two-inertia estimate with the DMF taken as rigid."""
    J = pl.driveline.J
    jp, jc, jw = J[P] * i * i, (J[E] + J[S1]) * i * i + J[OUT], J[W]
    kd, kh, cd, ch = pl.k_dmf * i * i, pl.k_hs, pl.c_dmf * i * i, pl.c_hs
    m = np.diag([jp, jc, jw])
    k = np.array([[kd, -kd, 0.0], [-kd, kd + kh, -kh], [0.0, -kh, kh]])
    c = np.array([[cd, -cd, 0.0], [-cd, cd + ch, -ch], [0.0, -ch, ch]])
    a = np.block([[np.zeros((3, 3)), np.eye(3)], [-np.linalg.solve(m, k), -np.linalg.solve(m, c)]])
    freqs = sorted(abs(ev.imag) for ev in np.linalg.eigvals(a) if abs(ev.imag) > 1e-6)
    return freqs[0] / (2 * math.pi), math.sqrt(kh * (1 / (jc + jp) + 1 / jw)) / (2 * math.pi)


@pytest.mark.parametrize("gear", ["1", "2", "3"])  # from 5th on the half-shaft damping is past critical
def test_the_shuffle_mode_matches_the_analytic_chain(gear):
    pl, twist = _ring(gear)
    f_meas = _peak_hz(twist, pl.h)
    f_chain, f_two = _chain_hz(pl, pl.ratio[gear])
    assert 2.0 <= f_chain <= 10.0  # the shuffle band
    assert f_meas == pytest.approx(f_chain, rel=0.10)
    assert f_meas == pytest.approx(f_two, rel=0.3)  # the two-inertia estimate (DMF rigid, undamped): the same mode


def test_the_ringing_decays_with_the_half_shaft_damping():
    pl, twist = _ring("3", seconds=4.0)
    x = np.abs(twist - twist[-1000:].mean())
    assert x[-500:].max() < 0.3 * x[:500].max()
