"""Statistics that are merged window by window and give what the same statistic of the whole series gives: exact
percentiles from value counts, and the longest run of a condition across window edges. They let `hil analyze`
work through a long trace in windows with bounded memory (hil.analysis.windowed)."""

from __future__ import annotations

import math

import numpy as np


class ValueCounts:
    """Every value seen with how often, merged batch by batch: the percentiles of all of them, exactly as
    np.percentile (method "linear") of the whole series gives them. Memory holds the distinct values only (a
    signal's spacings or jitter take few: timestamps are whole microseconds). A single batch is kept as it is and
    handed to numpy itself (the whole trace at once: no sort for the counts)."""

    def __init__(self) -> None:
        self._one: np.ndarray | None = None
        self.values = np.zeros(0)
        self.counts = np.zeros(0, dtype=np.int64)

    def add(self, x: np.ndarray) -> None:
        if not len(x):
            return
        if self._one is None and not len(self.values):
            self._one = x
            return
        if self._one is not None:
            one, self._one = self._one, None
            self.values, self.counts = np.unique(one, return_counts=True)
        v, c = np.unique(x, return_counts=True)
        v, inv = np.unique(np.r_[self.values, v], return_inverse=True)
        self.counts = np.bincount(inv, weights=np.r_[self.counts, c], minlength=len(v)).astype(np.int64)
        self.values = v

    @property
    def n(self) -> int:
        return len(self._one) if self._one is not None else int(self.counts.sum())

    def _at(self, rank: np.ndarray) -> np.ndarray:
        """The values at these 0-based ranks of the sorted series."""
        return self.values[np.searchsorted(np.cumsum(self.counts), rank, side="right")]

    def percentile(self, q: list[float]) -> np.ndarray:
        """np.percentile(series, q), to the bit: the same virtual index, neighbours and interpolation (numpy's
        _lerp, which takes the upper neighbour's side from a weight of 0.5)."""
        if self._one is not None:
            return np.percentile(self._one, q)
        n = self.n
        quantiles = np.true_divide(np.asarray(q, dtype=float), 100)
        virtual = (n - 1) * quantiles
        prev = np.floor(virtual)
        nxt = np.minimum(prev + 1, n - 1)
        prev = np.minimum(prev, n - 1)
        gamma = virtual - prev
        a, b = self._at(prev.astype(np.int64)), self._at(nxt.astype(np.int64))
        diff = b - a
        out = a + diff * gamma
        upper = gamma >= 0.5
        out[upper] = (b - diff * (1 - gamma))[upper]
        return out

    def median(self) -> float:
        """np.median of the series (the mean of the two middle values of an even count, as numpy takes it)."""
        if self._one is not None:
            return float(np.median(self._one))
        n = self.n
        if n % 2:
            return float(self._at(np.array([n // 2]))[0])
        return float(np.mean(self._at(np.array([n // 2 - 1, n // 2]))))

    def max(self) -> float:
        return float(self._one.max()) if self._one is not None else float(self.values[-1])


class LongestRun:
    """The longest run of a condition over a series' samples, fed window by window in time order (each window's
    own samples only): the same (duration from its first to its last true sample, its start) as
    hil.analysis.safety.longest_run over the whole series, the first of equal ones. A run that reaches a window's
    last sample goes on into the next window's first. With `weights`, a run's size is the sum of its samples'
    weights instead of its duration (the distance rolled back)."""

    def __init__(self) -> None:
        self.best = 0.0
        self.best_start: float | None = None
        self._open_start: float | None = None  # the run still open at the last window's end: its start ...
        self._open_end = 0.0  # ... its last sample's time so far
        self._open_size = 0.0  # ... and its weights' sum so far

    def _close(self, start: float, size: float) -> None:
        if self.best_start is None or size > self.best:
            self.best, self.best_start = size, start

    def feed(self, mask: np.ndarray, t: np.ndarray, weights: np.ndarray | None = None) -> None:
        if not len(mask):
            return
        m = np.r_[False, np.asarray(mask, dtype=bool), False]
        edges = np.flatnonzero(m[1:] != m[:-1])
        starts, ends = edges[0::2], edges[1::2] - 1
        if weights is not None:
            csum = np.r_[0.0, np.cumsum(weights)]
            sizes = csum[ends + 1] - csum[starts]
        for i, (s, e) in enumerate(zip(starts.tolist(), ends.tolist())):
            start_t, end_t = float(t[s]), float(t[e])
            size = float(sizes[i]) if weights is not None else end_t - start_t
            if s == 0 and self._open_start is not None:  # the run from the window before goes on
                start_t = self._open_start
                size = self._open_size + size if weights is not None else end_t - start_t
            elif self._open_start is not None:  # the open run ended before this window's first sample
                self._close(self._open_start, self._open_size)
            self._open_start = None
            if e == len(mask) - 1:  # reaches the window's end: it may go on
                self._open_start, self._open_end, self._open_size = start_t, end_t, size
            else:
                self._close(start_t, size)
        if len(starts) == 0 and self._open_start is not None:  # a window without a true sample ends the open run
            self._close(self._open_start, self._open_size)
            self._open_start = None

    def result(self) -> tuple[float, float | None]:
        """(longest, its start), as longest_run gives it (0.0, None without a true sample)."""
        if self._open_start is not None:
            self._close(self._open_start, self._open_size)
            self._open_start = None
        if self.best_start is None:
            return 0.0, None
        return self.best, self.best_start


def core_slice(t: np.ndarray, core: tuple[float, float]) -> slice:
    """The rows of a time-sorted column inside a window's core [start, end)."""
    lo, hi = core
    i0 = 0 if lo == -math.inf else int(np.searchsorted(t, lo, side="left"))
    i1 = len(t) if hi == math.inf else int(np.searchsorted(t, hi, side="left"))
    return slice(i0, i1)


WHOLE: tuple[float, float] = (-math.inf, math.inf)
