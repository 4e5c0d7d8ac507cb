"""Vectorised candump -l parsing: the common line form is parsed for the whole file at once with numpy.

Fast path: `(<seconds>.<fraction>) <channel> <3 or 8 hex ID>#<even hex data, up to 8 bytes>[ R| T]`.
Every other line (remote, CAN FD, error frames, `.`-separated data, raw DLC suffix, screen format,
comments, garbage) is handed back by line number to the line-by-line parser.
"""

from __future__ import annotations

import numpy as np

_HEX = np.full(256, 255, dtype=np.uint8)
for _i, _c in enumerate(b"0123456789abcdef"):
    _HEX[_c] = _i
for _i, _c in enumerate(b"ABCDEF"):
    _HEX[_c] = 10 + _i
_DIGIT = np.full(256, 255, dtype=np.uint8)
for _i, _c in enumerate(b"0123456789"):
    _DIGIT[_c] = _i

TS_WIDTH = 24


def _first_per_line(pos: np.ndarray, starts: np.ndarray, n: int) -> tuple[np.ndarray, np.ndarray]:
    """For character positions `pos` (sorted): per line, the first position and the count."""
    line = np.searchsorted(starts, pos, side="right") - 1
    count = np.bincount(line, minlength=n)
    first = np.full(n, -1, dtype=np.int64)
    head = np.r_[True, line[1:] != line[:-1]] if len(line) else np.zeros(0, bool)
    first[line[head]] = pos[head]
    return first, count


def _digits_value(arr: np.ndarray, start: np.ndarray, width: int, table: np.ndarray, base: int):
    """Integer value of `width` digits from each start position (rows share the width); and a bad mask."""
    idx = start[:, None] + np.arange(width)
    d = table[arr[idx]]
    bad = np.any(d == 255, axis=1)
    weights = base ** np.arange(width - 1, -1, -1, dtype=np.int64)
    return d.astype(np.int64) @ weights, bad


def parse(buf: bytes):
    """Returns (line_no, t, can_id, data[n, 8], dlc) for fast-path lines and the line numbers (1-based)
    of all other non-empty lines."""
    arr = np.frombuffer(buf, dtype=np.uint8)
    nl = np.flatnonzero(arr == 10)
    starts = np.r_[0, nl + 1]
    ends = np.r_[nl, len(arr)]
    if len(starts) and starts[-1] >= len(arr):  # file ends with a newline
        starts, ends = starts[:-1], ends[:-1]
    n = len(starts)
    if n == 0:
        empty = np.zeros(0, dtype=np.int64)
        return empty, np.zeros(0), empty, np.zeros((0, 8), np.uint8), empty, empty
    cr = (ends > starts) & (arr[np.maximum(ends - 1, 0)] == 13)
    ends = ends - cr
    nonempty = ends > starts
    ok = nonempty & (arr[np.minimum(starts, len(arr) - 1)] == ord("("))

    close, n_close = _first_per_line(np.flatnonzero(arr == ord(")")), starts, n)
    hashes, n_hash = _first_per_line(np.flatnonzero(arr == ord("#")), starts, n)
    ok &= (n_close == 1) & (n_hash == 1) & (close > starts) & (hashes > close)
    spaces = np.r_[np.flatnonzero(arr == ord(" ")), len(arr) + 16]  # sentinel: never empty
    i_before = np.searchsorted(spaces, hashes) - 1
    id_start = np.where(i_before >= 0, spaces[np.maximum(i_before, 0)] + 1, -1)
    ok &= id_start > close + 2
    i_after = np.searchsorted(spaces, hashes)
    next_space = spaces[np.minimum(i_after, len(spaces) - 1)]
    data_end = np.where(next_space < ends, next_space, ends)
    # anything after the data must be a direction marker " R" / " T"
    tail_ok = (data_end == ends) | (
        (ends - data_end == 2) & np.isin(arr[np.minimum(data_end + 1, len(arr) - 1)], (ord("R"), ord("T")))
    )
    ok &= tail_ok
    id_len = hashes - id_start
    ok &= (id_len == 3) | (id_len == 8)
    d_len = data_end - hashes - 1
    ok &= (d_len >= 0) & (d_len <= 16) & (d_len % 2 == 0)

    rows = np.flatnonzero(ok)
    m = len(rows)
    bad = np.zeros(m, dtype=bool)
    can_id = np.zeros(m, dtype=np.int64)
    for width in (3, 8):
        sel = id_len[rows] == width
        if sel.any():
            v, b = _digits_value(arr, id_start[rows[sel]], width, _HEX, 16)
            can_id[sel], bad[sel] = v, b
    # error frames carry the CAN_ERR_FLAG in an 8-digit ID: leave them to the line parser
    bad |= (id_len[rows] == 8) & ((can_id & 0x20000000) != 0)
    # data: hex pairs, padded with zeros beyond the DLC
    cols16 = np.arange(16)
    didx = np.minimum(hashes[rows, None] + 1 + cols16, len(arr) - 1)
    dvals = _HEX[arr[didx]]
    dvalid = cols16 < d_len[rows, None]
    bad |= np.any(dvalid & (dvals == 255), axis=1)
    dv = np.where(dvalid, dvals, 0).astype(np.uint8)
    data = (dv[:, 0::2] << 4) | dv[:, 1::2]
    dlc = (d_len[rows] // 2).astype(np.int16)
    # timestamps: rows grouped by (length, dot position), usually one group; exact integer arithmetic
    t_start = starts[rows] + 1
    t_len = close[rows] - t_start
    t = np.zeros(m)
    bad |= (t_len < 1) | (t_len > TS_WIDTH)
    dot_pos = np.full(m, -1, dtype=np.int64)
    dots = np.flatnonzero(arr == ord("."))
    j = np.searchsorted(dots, t_start)
    cand = dots[np.minimum(j, len(dots) - 1)] if len(dots) else np.full(m, -1)
    has = (cand >= t_start) & (cand < close[rows]) if len(dots) else np.zeros(m, bool)
    dot_pos[has] = (cand - t_start)[has]
    dot_pos[~has] = t_len[~has]  # integer seconds only
    keys = t_len * 64 + dot_pos
    for key in np.unique(keys[~bad]):
        sel = (keys == key) & ~bad
        tl, dp = int(key // 64), int(key % 64)
        start_sel = t_start[sel]
        ip, b1 = _digits_value(arr, start_sel, dp, _DIGIT, 10) if dp > 0 else (np.zeros(sel.sum(), np.int64), False)
        nf = tl - dp - 1
        if nf > 0:
            fp, b2 = _digits_value(arr, start_sel + dp + 1, nf, _DIGIT, 10)
            t[sel] = ip + fp / 10.0**nf
        else:
            b2 = False
            t[sel] = ip
        bad[np.flatnonzero(sel)] |= b1 | b2

    good = ~bad
    fast_rows = rows[good]
    others = np.setdiff1d(np.flatnonzero(nonempty), fast_rows, assume_unique=True)
    return fast_rows + 1, t[good], can_id[good], data[good], dlc[good], others + 1
