"""A 2nd-order Butterworth low-pass applied forwards and backwards (zero phase), as scipy.signal's
butter(2, wn) and filtfilt(b, a, x) compute it, without importing scipy.signal (about a second and
tens of MB at start-up, for one biquad). tests/test_analysis_filters.py checks both against scipy."""

from __future__ import annotations

import math

import numpy as np

_PIECE = 1 << 16  # samples per piece of the recursion


def butter2_lowpass(wn: float) -> tuple[tuple[float, float, float], tuple[float, float, float]]:
    """(b, a) of the digital 2nd-order Butterworth low-pass with cut-off `wn` (a fraction of Nyquist, 0..1):
    the bilinear transform of the analogue prototype, pre-warped so that the cut-off is exact."""
    k = math.tan(math.pi * wn / 2.0)
    q = math.sqrt(2.0)
    norm = 1.0 / (1.0 + q * k + k * k)
    b0 = k * k * norm
    return (b0, 2.0 * b0, b0), (1.0, 2.0 * (k * k - 1.0) * norm, (1.0 - q * k + k * k) * norm)


def _steady_state(b: tuple[float, float, float], a: tuple[float, float, float]) -> tuple[float, float]:
    """The filter's state for a unit step held forever (scipy.signal.lfilter_zi), for a biquad."""
    c0, c1 = b[1] - a[1] * b[0], b[2] - a[2] * b[0]
    # (I - A^T) z = c with A the companion matrix of a: [[1 + a1, -1], [a2, 1]] z = c
    det = (1.0 + a[1]) + a[2]
    z0 = (c0 + c1) / det
    return z0, c1 - a[2] * z0


def _biquad(
    b: tuple[float, float, float], a: tuple[float, float, float], x: np.ndarray, z0: float, z1: float
) -> np.ndarray:
    """Direct form II transposed over x, from state (z0, z1); in pieces, so that a long signal is never a list of
    Python floats all at once."""
    b0, b1, b2 = b
    a1, a2 = a[1], a[2]
    out = np.empty(len(x))
    for i in range(0, len(x), _PIECE):
        xs: list[float] = x[i : i + _PIECE].tolist()
        ys = [0.0] * len(xs)
        for n in range(len(xs)):
            xn = xs[n]
            yn = b0 * xn + z0
            z0 = b1 * xn - a1 * yn + z1
            z1 = b2 * xn - a2 * yn
            ys[n] = yn
        out[i : i + len(ys)] = ys
    return out


def filtfilt2(b: tuple[float, float, float], a: tuple[float, float, float], x: np.ndarray) -> np.ndarray:
    """Zero-phase filtering as scipy.signal.filtfilt(b, a, x) with its defaults: odd extension by 3 * 3 samples
    at each end, each pass started from the steady state of its first sample."""
    pad = 9
    x = np.asarray(x, dtype=float)
    if len(x) <= pad:
        raise ValueError(f"filtfilt2 needs more than {pad} samples, got {len(x)}")
    ext = np.concatenate((2.0 * x[0] - x[pad:0:-1], x, 2.0 * x[-1] - x[-2 : -(pad + 2) : -1]))
    s0, s1 = _steady_state(b, a)
    fwd = _biquad(b, a, ext, s0 * ext[0], s1 * ext[0])[::-1]
    back = _biquad(b, a, fwd, s0 * fwd[0], s1 * fwd[0])[::-1]
    return back[pad:-pad].copy()
