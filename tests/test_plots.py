"""The figures' data: reduced to what their pixels can show (hil/analysis/plots.py)."""

import numpy as np


def test_a_figure_line_is_reduced_to_its_pixel_columns_and_keeps_its_spikes():
    """Figures are drawn from min/max per pixel column (a WLTC's 180 000 samples per line to 2400): a one-sample
    spike still reaches its pixel, and the times stay in order."""
    from hil.analysis.plots import reduce_to_columns

    t = np.arange(100_000) * 1e-3
    v = np.sin(t)
    v[54_321] = 50.0
    v[12_345] = -50.0
    tt, vv = reduce_to_columns(t, v, 1000)
    assert len(tt) == 2000 and np.all(np.diff(tt) > 0)
    assert vv.max() == 50.0 and tt[np.argmax(vv)] == t[54_321] and vv.min() == -50.0
    short_t, short_v = reduce_to_columns(t[:3000], v[:3000], 1000)
    assert len(short_t) == 3000  # fewer than 4 samples per column: drawn as they are
