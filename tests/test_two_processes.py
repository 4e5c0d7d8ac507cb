"""`hil plant` and `hil tcu` as two real processes on a python-can bus (udp_multicast in a private
network namespace, so it works where the kernel has no vcan and never leaves this machine)."""

import json
import os
import shutil
import subprocess
import sys

import pytest

GROUP = "239.74.163.2"
# Full speed: the real-time runner at speed 1, with the same stall guard as the SocketCAN suite (5 ms), and
# both processes on one CPU, as there: a loaded machine then delays both alike instead of one timing the other out
SPEED = 1.0
RT = f"--max-lag-ms 5 --cpus {max(os.sched_getaffinity(0))}"

needs_netns = pytest.mark.skipif(
    os.geteuid() != 0 or shutil.which("unshare") is None, reason="needs root and unshare for a private netns"
)


def in_netns(cmd: str, timeout: float = 180) -> subprocess.CompletedProcess:
    script = f"ip link set lo up && ip route add 239.0.0.0/8 dev lo && {cmd}"
    return subprocess.run(["unshare", "-n", "sh", "-c", script], capture_output=True, text=True, timeout=timeout)


@needs_netns
def test_plant_and_tcu_processes_shift_over_udp_multicast(tmp_path):
    out = tmp_path / "udp"
    r = in_netns(
        f"{sys.executable} -P -m hil.cli run upshift --bus udp_multicast:{GROUP} --speed {SPEED} --duration 8 "
        f"--rt-args '{RT}' --out {out} --no-plots"
    )
    assert r.returncode == 0, r.stderr
    rep = json.loads((out / "report.json").read_text())
    assert rep["exit_codes"] == {"tcu": 0, "plant": 0}, rep["stderr"]
    done = [(s["from_gear"], s["to_gear"]) for s in rep["shifts"] if s["completed"]]
    assert ("1", "2") in done, rep["shifts"]  # the same first shift as in virtual time
    assert rep["e2e_errors"] == 0
    assert rep["plant_stats"]["timeouts"] == 0  # (the TCU times out once the plant has ended: not counted)
    assert rep["frames"] > 5000
    # timing counters are reported (a loaded machine may show late steps; they are counted, not hidden)
    assert rep["plant_stats"]["steps"] >= 7900 and "worst_lateness_us" in rep["plant_stats"]


@needs_netns
def test_killed_tcu_drives_clutches_open(tmp_path):
    """SIGKILL the TCU: the plant times out, uses the fail-safe (drain) and keeps running."""
    stats = tmp_path / "plant.json"
    py = sys.executable
    cmd = (
        f"{py} -P -m hil.cli tcu -i udp_multicast -c {GROUP} --speed {SPEED} {RT} & TCU=$!; "
        f"{py} -P -m hil.cli plant -i udp_multicast -c {GROUP} --speed {SPEED} {RT} --scenario upshift --duration 9 "
        f"--stats-json {stats} & PLANT=$!; "
        f"sleep {6.5 / SPEED}; kill -9 $TCU; wait $PLANT"
    )
    r = in_netns(cmd)
    assert r.returncode == 0, r.stderr
    st = json.loads(stats.read_text())
    assert st["steps"] == 9000  # the plant ran to its end
    assert any(name == "TCU_ClutchCmd" for _, name in st["timeout_events"])
    last = st["last_outputs"]
    assert last["T_C1_Cap"] == 0.0 and last["T_C2_Cap"] == 0.0  # both clutches open
    assert last["p_Cyl1"] < 1.0 and last["p_Cyl2"] < 1.0
