"""In-process CAN bus in simulated time, with the python-can `BusABC` interface.

One `VirtualCanHub` is the wire; each node opens a `VirtualBus` on it. Frames
are arbitrated by ID (lowest wins) and delivered when their transmission ends,
using the worst-case stuffed frame length at the hub's bit rate. Nothing here
reads a clock: the runner moves the hub's time forward, so runs are
deterministic.
"""

from __future__ import annotations

import collections

import can

from hil.can.virtual_hub import VirtualCanHub

__all__ = ["VirtualBus", "VirtualCanHub"]


class VirtualBus(can.BusABC):
    """One node's connection to a `VirtualCanHub`."""

    def __init__(self, hub: VirtualCanHub, receive_own_messages: bool = False, **kwargs) -> None:
        self.hub = hub
        self.receive_own_messages = receive_own_messages
        self._queue: collections.deque[can.Message] = collections.deque()
        self.channel_info = f"virtual hub {hub.channel} @ {hub.bitrate} bit/s"
        super().__init__(channel=hub.channel, **kwargs)
        hub.attach(self)

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        self.hub.submit(msg, self)

    def recv(self, timeout: float | None = None) -> can.Message | None:
        """BusABC.recv without its wall-clock wait loop: in simulated time nothing arrives while waiting."""
        queue = self._queue
        while queue:
            msg = queue.popleft()
            if self._filters is None or self._matches_filters(msg):
                return msg
        return None

    def _recv_internal(self, timeout: float | None):
        if self._queue:
            return self._queue.popleft(), False
        return None, False

    def shutdown(self) -> None:
        self.hub.detach(self)
        super().shutdown()
