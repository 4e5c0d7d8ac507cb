"""In-process CAN bus in simulated time, with the python-can `BusABC` interface.

One `VirtualCanHub` is the wire; each node opens a `VirtualBus` on it. Frames
are arbitrated by ID (lowest wins) and delivered when their transmission ends,
using the worst-case stuffed frame length at the hub's bit rate. Nothing here
reads a clock: the runner moves the hub's time forward, so runs are
deterministic.
"""

from __future__ import annotations

import collections
from collections.abc import Callable

import can

from hil.can.virtual_hub import Endpoint, Frame, VirtualCanHub, frame_of, message_of

__all__ = ["VirtualBus", "VirtualCanHub"]


class VirtualBus(can.BusABC):
    """One node's connection to a `VirtualCanHub`. Besides `send`/`recv` (python-can Messages) it gives `direct()`
    access, the path the nodes use (plain tuples). Its port on the hub is `endpoint` (compiled)."""

    def __init__(self, hub: VirtualCanHub, receive_own_messages: bool = False, **kwargs) -> None:
        self.hub = hub
        self.endpoint = Endpoint(hub, receive_own_messages)
        self._queue = self.endpoint.queue
        self.channel_info = f"virtual hub {hub.channel} @ {hub.bitrate} bit/s"
        super().__init__(channel=hub.channel, **kwargs)
        hub.attach(self.endpoint)

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        self.endpoint.send(frame_of(msg))

    def recv(self, timeout: float | None = None) -> can.Message | None:
        """BusABC.recv without its wall-clock wait loop: in simulated time nothing arrives while waiting."""
        queue = self._queue
        while queue:
            ts, frame, is_rx = queue.popleft()
            msg = message_of(ts, frame, self.hub.channel, is_rx)
            if self._filters is None or self._matches_filters(msg):
                return msg
        return None

    def direct(self) -> tuple[collections.deque, Callable[[Frame], None]] | None:
        """(receive queue, send) of the compiled port, for a caller that pops (ts, frame, is_rx) itself and sends
        frames: the node's path, which needs no Python method per frame; None once filters are set (then `recv`)."""
        return None if self._filters is not None else (self._queue, self.endpoint.send)

    def _recv_internal(self, timeout: float | None):
        msg = self.recv()
        return msg, True

    def shutdown(self) -> None:
        self.hub.detach(self.endpoint)
        super().shutdown()
