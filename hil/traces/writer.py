"""candump -l compatible trace writing: `(timestamp) channel ID#DATA`, one frame a line.

Sample line: `(0.002270) vcan0 110#3A01A00F2800C012`
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from pathlib import Path
from typing import BinaryIO, Protocol

import can
import numpy as np

from hil.can.virtual_hub import Frame, message_of
from hil.traces import C_CANDUMP, CAN_ERR_FLAG

_BLOCK_LINES = 4096  # lines joined and written at once: one write call per block instead of per frame
_HEX = np.frombuffer(b"0123456789ABCDEF", np.uint8)
_POW10 = 10 ** np.arange(19, dtype=np.int64)
_DIGITS3 = np.frombuffer(b"".join(b"%03d" % i for i in range(1000)), np.uint8).reshape(1000, 3)  # "000".."999"


def format_lines(us: np.ndarray, arb: np.ndarray, ext: np.ndarray, data: Sequence[bytes], channel: str) -> bytes | None:
    """The candump -l lines of classic data frames (times in whole us, IDs, extended or not, payloads of at most 8
    bytes), formatted all at once with numpy: each line's characters laid out in a fixed grid and the unused cells
    dropped. The same bytes as format_frame line by line; None for what it does not lay out (a payload over 8
    bytes, a negative time, a standard ID over 0xFFF)."""
    n = len(us)
    lens = np.fromiter(map(len, data), np.int64, n)
    if n == 0 or (us < 0).any() or (lens > 8).any():
        return None
    if ((arb > 0xFFF) & ~ext).any():  # "%03X" of an out-of-range standard ID is longer than 3
        return None
    cols: list[tuple[np.ndarray, np.ndarray]] = []

    def const(text: bytes) -> None:
        cols.append((np.broadcast_to(np.frombuffer(text, np.uint8), (n, len(text))), np.ones((n, len(text)), bool)))

    def digits(v: np.ndarray, width: int, keep: np.ndarray, hexadecimal: bool = False) -> None:
        pos = np.arange(width - 1, -1, -1, dtype=np.int64)  # the digit's place, most significant first
        d = (v[:, None] >> (4 * pos)) & 15 if hexadecimal else (v[:, None] // _POW10[pos]) % 10
        cols.append((_HEX[d], keep))

    sec, frac = us // 1_000_000, us % 1_000_000
    width = max(1, int(np.searchsorted(_POW10, int(sec.max()), side="right")))
    nd = np.maximum(1, np.searchsorted(_POW10, sec, side="right"))  # digits of each second count
    const(b"(")
    digits(sec, width, np.arange(width - 1, -1, -1)[None, :] < nd[:, None])
    const(b".")
    cols.append((np.hstack([_DIGITS3[frac // 1000], _DIGITS3[frac % 1000]]), np.ones((n, 6), bool)))
    const(f") {channel} ".encode("ascii"))
    digits(arb, 8, ext[:, None] | (np.arange(8)[None, :] >= 5), hexadecimal=True)
    const(b"#")
    flat = np.frombuffer(b"".join(data) + bytes(8), np.uint8)
    start = np.r_[0, np.cumsum(lens)[:-1]]
    mat = flat[start[:, None] + np.arange(8)[None, :]]
    nib = np.stack([mat >> 4, mat & 15], axis=2).reshape(n, 16)  # (a 256-entry table of pairs gathers slower)
    cols.append((_HEX[nib], np.arange(16)[None, :] < 2 * lens[:, None]))
    const(b"\n")
    chars = np.hstack([c for c, _ in cols])
    keep = np.hstack([np.broadcast_to(k, c.shape) for c, k in cols])
    return chars[keep].tobytes()


def format_frame(ts: float, channel: str, msg: can.Message) -> str:
    """One candump -l line for `msg` at time `ts` (seconds)."""
    ident = f"{msg.arbitration_id:08X}" if msg.is_extended_id else f"{msg.arbitration_id:03X}"
    if msg.is_error_frame:
        ident = f"{CAN_ERR_FLAG | msg.arbitration_id:08X}"
    if msg.is_remote_frame:
        body = "R" if msg.dlc == 0 else f"R{msg.dlc}"
    elif msg.is_fd:
        flags = (0x01 if msg.bitrate_switch else 0) | (0x02 if msg.error_state_indicator else 0)
        body = f"#{flags:X}{bytes(msg.data).hex().upper()}"
    else:
        body = bytes(msg.data).hex().upper()
    return f"({ts:.6f}) {channel} {ident}#{body}\n"


class Recorder(Protocol):
    """A run's recording of the hub (CandumpWriter.recorder): called with (end of transmission ns, frame)."""

    def __call__(self, end_ns: int, frame: Frame) -> None: ...

    @property
    def pending(self) -> int: ...

    def take(self) -> tuple[bytes, int]: ...


class _ListRecorder:
    """The recording where the C module was not built: the frames kept, formatted a block at a time."""

    def __init__(self, format_recorded: Callable[[list[tuple[int, Frame]]], bytes]) -> None:
        self.frames: list[tuple[int, Frame]] = []
        self._format = format_recorded

    def __call__(self, end_ns: int, frame: Frame) -> None:
        self.frames.append((end_ns, frame))

    @property
    def pending(self) -> int:
        return len(self.frames)

    def take(self) -> tuple[bytes, int]:
        frames, self.frames = self.frames, []
        return self._format(frames), len(frames)


class CandumpWriter:
    """Writes frames as candump -l lines, in blocks; flushed and closed exactly once.

    Called with (ts, frame) it is a tap of the virtual hub (`hil.can.virtual_hub.Tap`), a line per frame; a run
    records into its `recorder()` instead, a line formatted per frame in C and written a block at a time."""

    def __init__(self, path: str | Path, channel: str = "vcan0") -> None:
        self.path = Path(path)
        self.channel = channel
        self.frames = 0
        self._file: BinaryIO | None = open(self.path, "wb", buffering=1 << 16)
        self._lines: list[str] = []
        self._prefix: dict[tuple[int, bool], str] = {}  # ") vcan0 110#" per (ID, extended)

    def _add(self, line: str) -> None:
        lines = self._lines
        lines.append(line)
        self.frames += 1
        if len(lines) >= _BLOCK_LINES:
            self._write_lines()

    def write(self, ts: float, msg: can.Message) -> None:
        if self._file is not None:
            self._add(format_frame(ts, self.channel, msg))

    def __call__(self, ts: float, frame: Frame) -> None:
        if self._file is not None:
            self._add(self.line(ts, frame))

    def line(self, ts: float, frame: Frame) -> str:
        """The candump -l line of one frame of the hub at `ts` (s)."""
        arb, ext, data, special = frame
        if special is not None:
            return format_frame(ts, self.channel, message_of(ts, frame, self.channel, True))
        key = (arb, ext)
        prefix = self._prefix.get(key)
        if prefix is None:
            prefix = self._prefix[key] = f") {self.channel} {arb:08X}#" if ext else f") {self.channel} {arb:03X}#"
        return f"({ts:.6f}{prefix}{data.hex().upper()}\n"

    def recorder(self) -> Recorder:
        """What a run's hub records into (VirtualCanHub.recording), called for every frame on the wire; its lines
        reach this file with write_taken(recorder). In C (LineRecorder: each frame's line formatted at once, so
        that the frames are not kept alive until a block is written), else the frames in a list."""
        if C_CANDUMP is not None:
            return C_CANDUMP.LineRecorder(self.channel, lambda end_ns, frame: self.line(end_ns / 1e9, frame).encode())
        return _ListRecorder(self.format_recorded)

    def write_taken(self, recorder: Recorder) -> None:
        """What `recorder` (of recorder()) holds, written and handed over."""
        self._write_block(*recorder.take())

    def write_recorded(self, recorded: list[tuple[int, Frame]]) -> None:
        """Frames as the hub recorded them (end of transmission in ns, frame), in order (format_recorded)."""
        if self._file is not None and recorded:
            self._write_block(self.format_recorded(recorded), len(recorded))

    def format_recorded(self, recorded: list[tuple[int, Frame]]) -> bytes:
        """The lines of frames as the hub recorded them: formatted as one block where they are classic data frames
        at whole microseconds, else one by one (the same lines as the tap's)."""
        # (comprehensions: zip(*recorded) over thousands of frames costs a microsecond a frame)
        ns = np.array([r[0] for r in recorded], dtype=np.int64)
        if recorded and all(r[1][3] is None for r in recorded) and not (ns % 1000).any():
            arb = np.array([r[1][0] for r in recorded], dtype=np.int64)
            ext = np.array([r[1][1] for r in recorded], dtype=bool)
            block = format_lines(ns // 1000, arb, ext, [r[1][2] for r in recorded], self.channel)
            if block is not None:
                return block
        return "".join([self.line(end_ns / 1e9, frame) for end_ns, frame in recorded]).encode("ascii")

    def _write_block(self, lines: bytes, n: int) -> None:
        if self._file is not None and n:
            self._write_lines()
            self._file.write(lines)
            self.frames += n

    def _write_lines(self) -> None:
        if self._file is not None and self._lines:
            self._file.write("".join(self._lines).encode("ascii"))
        self._lines.clear()

    def flush(self) -> None:
        if self._file is not None:
            self._write_lines()
            self._file.flush()

    def close(self) -> None:
        if self._file is not None:
            self.flush()
            self._file.close()
            self._file = None

    def __enter__(self) -> CandumpWriter:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
