"""Bus selection with python-can's conventions, plus `--bus auto|virtual|<interface>:<channel>`."""

from __future__ import annotations

import os
import socket
import struct
from pathlib import Path

import can

#: Receive buffer asked for on a SocketCAN or udp_multicast socket. The kernel default (rmem_default, ~208 KiB, ~270
#: frames) overflows when a burst arrives while the process sleeps between steps at a low --speed, or while a
#: recorder waits for the CPU on a loaded machine in synchronised time (which runs as fast as the nodes can).
RX_BUFFER_BYTES = 4 << 20
_SO_RCVBUFFORCE = 33  # <asm-generic/socket.h>: like SO_RCVBUF but beyond rmem_max (CAP_NET_ADMIN)
_SO_MEMINFO = 55  # u32[SK_MEMINFO_VARS]; entry 8 counts frames the kernel dropped for this socket
_SK_MEMINFO_DROPS = 8


class BusError(Exception):
    """The requested bus cannot be opened; the message says why and what to do."""


def vcan_exists(channel: str = "vcan0") -> bool:
    return Path(f"/sys/class/net/{channel}").exists()


def resolve(spec: str) -> tuple[str, str | None]:
    """'auto' -> ('socketcan','vcan0') or ('virtual', None); 'iface:chan' -> (iface, chan)."""
    if spec == "auto":
        return ("socketcan", "vcan0") if vcan_exists("vcan0") else ("virtual", None)
    if spec == "virtual":
        return "virtual", None
    iface, sep, chan = spec.partition(":")
    if not sep or not iface or not chan:
        raise BusError(f"bad --bus '{spec}': use auto, virtual or <interface>:<channel> (e.g. socketcan:vcan0)")
    if iface not in can.VALID_INTERFACES:
        raise BusError(f"unknown interface '{iface}' (python-can knows: {', '.join(sorted(can.VALID_INTERFACES))})")
    return iface, chan


def bus_config(interface: str | None, channel: str | None) -> dict:
    """Explicit options first, then python-can's environment and config files, then socketcan on vcan0."""
    cfg: dict = {}
    if interface:
        cfg["interface"] = interface
    if channel:
        cfg["channel"] = channel
    if "interface" not in cfg:
        try:
            found = can.util.load_config()
        except (can.CanInterfaceNotImplementedError, ValueError):
            found = {}  # type: ignore[assignment]  # python-can's BusConfig is a TypedDict
        if found.get("interface"):
            cfg.setdefault("interface", found["interface"])
            if found.get("channel") is not None:
                cfg.setdefault("channel", found["channel"])
    cfg.setdefault("interface", os.environ.get("CAN_INTERFACE") or "socketcan")
    cfg.setdefault("channel", os.environ.get("CAN_CHANNEL") or "vcan0")
    return cfg


def open_bus(interface: str | None, channel: str | None, **kwargs) -> can.BusABC:
    cfg = {**bus_config(interface, channel), **kwargs}
    if cfg["interface"] == "socketcan" and not vcan_exists(str(cfg["channel"])):
        raise BusError(
            f"CAN interface {cfg['channel']} does not exist. Hint: `sudo hil vcan up` creates vcan0; "
            "without kernel CAN use `hil run --bus virtual` or `--bus udp_multicast:239.0.0.1`"
        )
    try:
        bus = can.Bus(**cfg)
    except (can.CanError, OSError, ValueError, ImportError) as exc:
        raise BusError(f"cannot open {cfg['interface']}:{cfg['channel']}: {exc}") from None
    enlarge_rx_buffer(bus)
    return bus


def _raw_socket(bus: can.BusABC) -> socket.socket | None:
    sock = getattr(bus, "socket", None)  # python-can's SocketcanBus
    if sock is None:  # its UdpMulticastBus: the datagram socket of its multicast group
        sock = getattr(getattr(bus, "_multicast", None), "_socket", None)
    return sock if isinstance(sock, socket.socket) else None


def enlarge_rx_buffer(bus: can.BusABC, size: int = RX_BUFFER_BYTES) -> int | None:
    """Ask for a `size`-byte receive buffer (forced past rmem_max where permitted); the size granted, or None."""
    sock = _raw_socket(bus)
    if sock is None:
        return None
    for opt in (_SO_RCVBUFFORCE, socket.SO_RCVBUF):
        try:
            sock.setsockopt(socket.SOL_SOCKET, opt, size)
            break
        except OSError:
            continue
    return sock.getsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF)


def kernel_rx_drops(bus: can.BusABC) -> int | None:
    """Frames the kernel dropped for this bus's socket (receive buffer full); None where not known."""
    sock = _raw_socket(bus)
    if sock is None:
        return None
    try:
        info = sock.getsockopt(socket.SOL_SOCKET, _SO_MEMINFO, 4 * (_SK_MEMINFO_DROPS + 1))
    except OSError:
        return None
    return struct.unpack_from(f"{_SK_MEMINFO_DROPS + 1}I", info)[_SK_MEMINFO_DROPS]
