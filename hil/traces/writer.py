"""candump -l compatible trace writing: `(timestamp) channel ID#DATA`, one frame a line.

Sample line: `(0.002270) vcan0 110#3A01A00F2800C012`
"""

from __future__ import annotations

import io
from pathlib import Path

import can

from hil.can.virtual_hub import Frame, message_of
from hil.traces import CAN_ERR_FLAG

_BLOCK_LINES = 4096  # lines joined and written at once: one write call per block instead of per frame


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


class CandumpWriter:
    """Writes frames as candump -l lines, in blocks; flushed and closed exactly once.

    Called with (ts, frame) it is a tap of the virtual hub (`hil.can.virtual_hub.Tap`)."""

    def __init__(self, path: str | Path, channel: str = "vcan0") -> None:
        self.path = Path(path)
        self.channel = channel
        self.frames = 0
        self._file: io.TextIOWrapper | None = open(self.path, "w", buffering=1 << 16, encoding="ascii")
        self._lines: list[str] = []
        self._prefix: dict[tuple[int, bool], str] = {}  # ") vcan0 110#" per (ID, extended)

    def _add(self, line: str) -> None:
        lines = self._lines
        lines.append(line)
        self.frames += 1
        if len(lines) >= _BLOCK_LINES:
            self.flush()

    def write(self, ts: float, msg: can.Message) -> None:
        if self._file is not None:
            self._add(format_frame(ts, self.channel, msg))

    def __call__(self, ts: float, frame: Frame) -> None:
        if self._file is None:
            return
        arb, ext, data, special = frame
        if special is not None:
            self._add(format_frame(ts, self.channel, message_of(ts, frame, self.channel, True)))
            return
        key = (arb, ext)
        prefix = self._prefix.get(key)
        if prefix is None:
            prefix = self._prefix[key] = f") {self.channel} {arb:08X}#" if ext else f") {self.channel} {arb:03X}#"
        self._add(f"({ts:.6f}{prefix}{data.hex().upper()}\n")

    def flush(self) -> None:
        if self._file is not None:
            if self._lines:
                self._file.write("".join(self._lines))
                self._lines.clear()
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
