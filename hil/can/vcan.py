"""vcan0 management, and running a command where a vcan0 exists (in a virtme-ng VM when the kernel lacks CAN)."""

from __future__ import annotations

import glob
import os
import shlex
import shutil
import subprocess
import sys

from hil.can.buses import BusError, vcan_exists

GUEST_SETUP = "modprobe vcan && modprobe can_raw && ip link add dev vcan0 type vcan && ip link set up vcan0"


def kernel_has_can() -> bool:
    import socket

    try:
        s = socket.socket(socket.AF_CAN, socket.SOCK_RAW, socket.CAN_RAW)
        s.close()
        return True
    except (OSError, AttributeError):
        return False


def vcan_up(channel: str = "vcan0") -> int:
    if vcan_exists(channel):
        print(f"{channel} already exists")
        return 0
    subprocess.run(["modprobe", "vcan"], check=False, capture_output=True)
    r = subprocess.run(["ip", "link", "add", "dev", channel, "type", "vcan"], capture_output=True, text=True)
    if r.returncode != 0:
        why = r.stderr.strip() or "ip link failed"
        raise BusError(
            f"cannot create {channel}: {why}. The kernel may lack CAN support (needs root and the vcan "
            "module); `hil vcan exec -- CMD` runs CMD in a VM with a vcan0 instead"
        )
    subprocess.run(["ip", "link", "set", "up", channel], check=True)
    print(f"{channel} is up")
    return 0


def vcan_down(channel: str = "vcan0") -> int:
    if not vcan_exists(channel):
        print(f"{channel} does not exist")
        return 0
    subprocess.run(["ip", "link", "delete", channel], check=True)
    return 0


def guest_kernel() -> str | None:
    kernels = sorted(glob.glob("/boot/vmlinuz-*"))
    return kernels[-1] if kernels else None


def vcan_exec(cmd: list[str], rwdir: str = ".") -> int:
    """Run cmd with a vcan0: here if the kernel has CAN, else in a virtme-ng VM (TCG, ~20x slower)."""
    if cmd and cmd[0] == "--":
        cmd = cmd[1:]
    if not cmd:
        raise BusError("usage: hil vcan exec -- CMD [ARGS]")
    if kernel_has_can():
        if not vcan_exists("vcan0"):
            vcan_up("vcan0")
        return subprocess.call(cmd)
    vng = shutil.which("vng")
    kernel = guest_kernel()
    if vng is None or kernel is None:
        raise BusError(
            "this kernel has no CAN and no VM is available: install virtme-ng (pip) and the Debian packages "
            "qemu-system-x86 linux-image-amd64 busybox-static can-utils"
        )
    env = os.environ.copy()
    env["PATH"] = os.path.dirname(sys.executable) + os.pathsep + env.get("PATH", "")
    rw = os.path.abspath(rwdir)
    inner = (
        f"{GUEST_SETUP} && cd {shlex.quote(os.getcwd())} && export PATH={shlex.quote(env['PATH'])} && "
        + shlex.join(cmd)
    )
    # TCG has no kvm-clock; the default HPET costs an emulated MMIO access per clock read (~8 us in the
    # guest, several per step), the TSC about a third of that
    argv = [vng, "--run", kernel, "--disable-kvm", "--force-9p", "--rwdir", rw, "--memory", "2G"]
    argv += ["--append", "clocksource=tsc tsc=reliable", "--exec", inner]
    return subprocess.call(argv, env=env)
