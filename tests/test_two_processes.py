"""`hil plant` and `hil tcu` as two real processes on a python-can bus (udp_multicast in a private
network namespace, so it works where the kernel has no vcan and never leaves this machine)."""

import functools
import json
import os
import shlex
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

GROUP = "239.74.163.2"
QUICK = Path(__file__).parent / "data" / "quick_upshift.toml"  # launch and 1->2 in 3.5 s
# Free-running at full speed: the real-time runner at speed 1 with a stall guard of 5 ms, both processes on one
# CPU, so that a loaded machine delays both alike. Margin: a stall of one process alone must exceed ~8 ms (RX
# timeout 10 ms less a 2 ms cycle) to time the other out; a busy host can still do that, so the free-running
# verdicts are on what load cannot change (the shift is done, no E2E error, timeouts counted and reported).
SPEED = 1.0
RT = f"--max-lag-ms 5 --cpus {max(os.sched_getaffinity(0))}"

NETNS_MISSING = (
    "needs root and unshare for a private netns" if os.geteuid() != 0 or shutil.which("unshare") is None else None
)


def needs_netns(test):
    """Skipped where a private network namespace cannot be made; failed instead where CI says it must be possible
    (HIL_EXPECT_NETNS=1), so that the two-process tests never pass there by not running."""

    @functools.wraps(test)
    def run(*args, **kwargs):
        if NETNS_MISSING:
            if os.environ.get("HIL_EXPECT_NETNS") == "1":
                pytest.fail(f"HIL_EXPECT_NETNS=1 but {NETNS_MISSING}")
            pytest.skip(NETNS_MISSING)
        return test(*args, **kwargs)

    return run


def in_netns(cmd: str, timeout: float = 180) -> subprocess.CompletedProcess:
    script = f"ip link set lo up && ip route add 239.0.0.0/8 dev lo && {cmd}"
    return subprocess.run(["unshare", "-n", "sh", "-c", script], capture_output=True, text=True, timeout=timeout)


@needs_netns
def test_plant_and_tcu_processes_shift_over_udp_multicast(tmp_path):
    out = tmp_path / "udp"
    r = in_netns(
        f"{sys.executable} -P -m hil.cli run {QUICK} --bus udp_multicast:{GROUP} --speed {SPEED} "
        f"--rt-args '{RT}' --out {out} --no-plots"
    )
    rep = json.loads((out / "report.json").read_text())
    assert rep["exit_codes"] == {"tcu": 0, "plant": 0}, rep["stderr"]
    plant, tcu = rep["plant_stats"], rep["tcu_stats"]
    assert plant["steps"] == 3500 and rep["frames"] > 5000
    # no frame is ever corrupted; a datagram lost by a loaded host is a counter gap, counted and reported
    assert plant["rejects"]["wrongcrc"] == tcu["rejects"]["wrongcrc"] == 0
    assert rep["e2e_errors"] == plant["e2e_errors"] + tcu["e2e_errors"]
    # each timeout counted where it happened and reported; the TCU's after the plant has ended do not count
    assert len(plant["timeout_events"]) == min(plant["timeouts"], 50)
    during = [t for t, _ in tcu["timeout_events"] if t <= tcu["last_rx_s"]]
    assert rep["timeouts"] == plant["timeouts"] + len(during)
    if rep["e2e_errors"] and not rep["timeouts"]:  # frames lost on a loaded host, not long enough for a timeout
        assert r.returncode == 1 and any("e2e" in f.lower() for f in rep["acceptance"]["failures"])
    elif rep["timeouts"] == 0:  # no stall beyond the margin and nothing lost: the run must then be clean
        first = rep["shifts"][0]
        assert (first["from_gear"], first["to_gear"], first["completed"]) == ("1", "2", True), rep["shifts"]
        assert rep["acceptance"]["passed"], rep["acceptance"]
        assert r.returncode == 0, r.stderr
    else:  # a stall beyond the margin is a timeout (the TCU then drains both clutches, and may never shift in the
        # 3.5 s): reported as a failed run that names it, never hidden
        assert r.returncode == 1 and not rep["acceptance"]["passed"]
        assert any(f.startswith("timeouts:") for f in rep["acceptance"]["failures"]), rep["acceptance"]["failures"]


@needs_netns
@pytest.mark.realtime
def test_the_free_running_upshift_at_speed_1_unpinned_passes_or_names_its_stall(tmp_path):
    """The product's main mode as a user runs it: two processes, each on its own clock (unpinned, speed 1), the
    whole up-shift. It passes its whole acceptance (six shifts, 7th), or, on a host too busy for the 10 ms margin,
    its report says which timeout and how late each process was: never a silent wrong verdict. The rail commands
    do not hunt whatever the load (they reversed 122-1661 times a run before the rail loop was made one-sided)."""
    out = tmp_path / "free"
    r = in_netns(
        f"{sys.executable} -P -m hil.cli run upshift --bus udp_multicast:{GROUP} --speed 1 --out {out} --no-plots",
        timeout=300,
    )
    rep = json.loads((out / "report.json").read_text())
    assert rep["exit_codes"] == {"tcu": 0, "plant": 0}, rep["stderr"]
    assert sum(rep["rail_command_reversals"].values()) <= 30, rep["rail_command_reversals"]
    assert all(s["t_request_s"] < 100.0 for s in rep["shifts"])  # seconds from the start, not the epoch
    if rep["acceptance"]["passed"]:
        assert [s["to_gear"] for s in rep["shifts"] if s["completed"]] == ["2", "3", "4", "5", "6", "7"]
        assert rep["final_gear"] == "7" and r.returncode == 0
    else:  # the only ways load may fail it, each named: a stall past the margin (a timeout, with each process's
        # lateness), or datagrams a loaded host lost (counter gaps); never a corrupted frame
        assert r.returncode == 1
        fails = rep["acceptance"]["failures"]
        assert rep["timeouts"] > 0 or rep["e2e_errors"] > 0, fails
        assert rep["plant_stats"]["rejects"]["wrongcrc"] == rep["tcu_stats"]["rejects"]["wrongcrc"] == 0
        if rep["timeouts"]:
            named = [f for f in fails if f.startswith("timeouts:")]
            assert named and "worst lateness" in named[0] and "first timeout" in named[0]
        else:
            assert any(f.startswith("e2e_errors:") for f in fails), fails


@needs_netns
def test_sync_two_processes_over_udp_multicast_equal_virtual_time(tmp_path):
    """`hil run --sync` on a real multi-process bus: the recorded frames equal the lockstep in-process run's
    byte for byte (timestamps and the sync pair aside), and so do the KPIs, however busy the machine is."""
    from hil.analysis.analyze import analyze
    from hil.runtime.run_spec import RunSpec
    from hil.runtime.session import run_in_virtual_time

    out = tmp_path / "sync"
    r = in_netns(
        f"{sys.executable} -P -m hil.cli run {QUICK} --bus udp_multicast:{GROUP} --sync --out {out} --no-plots"
    )
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr
    rep = json.loads((out / "report.json").read_text())
    assert rep["exit_codes"] == {"tcu": 0, "plant": 0}, rep["stderr"]
    # the recorder's socket (enlarged: synchronised time runs as fast as the nodes can) dropped nothing, and says so
    assert rep["recorder_rx_drops"] == 0 and rep["kernel_rx_drops"] == 0
    ref = run_in_virtual_time(RunSpec(QUICK, tmp_path / "virtual", plots=False, sync=True))

    def frames(path):
        lines = (path / "trace.log").read_text().splitlines()
        return [ln.split()[2].upper() for ln in lines if not ln.split()[2].upper().startswith(("3F0#", "3F1#"))]

    got, want = frames(out), frames(tmp_path / "virtual")
    assert len(got) == len(want) > 6000
    assert got == want
    assert rep["shifts"] == ref["shifts"] == analyze(str(out / "trace.log"))["shifts"]
    assert [(s["from_gear"], s["to_gear"], s["completed"]) for s in rep["shifts"]] == [("1", "2", True)]
    assert rep["e2e_errors"] == 0 and rep["timeouts"] == 0
    assert rep["plant_stats"]["sync_steps"] == rep["tcu_stats"]["sync_steps"] == 3500
    assert rep["acceptance"]["passed"], rep["acceptance"]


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


SENDER = """
import sys, time, can
from hil.can.codec import Codec
from hil.can.contract import Contract
codec = Codec(Contract.load())
bus = can.Bus(interface="udp_multicast", channel=sys.argv[1])
t_end = time.time() + float(sys.argv[2])
while time.time() < t_end:  # until the test stops it after the run; SET valve_stuck:2=0.5 again and again
    data = codec.encode("HIL_FaultCmd", {"FaultAction": 1, "FaultKind": 1, "FaultTarget": 2, "FaultValue": 0.5})
    bus.send(can.Message(arbitration_id=0x3F8, data=data, is_extended_id=False))
    time.sleep(0.2)
bus.shutdown()
"""


def _faults_page(out):
    from hil.can.contract import Contract
    from hil.traces.reader import decode_trace, read_candump

    h = decode_trace(Contract.load(), read_candump(out / "trace.log"))["HIL_Health"]
    page = h["HealthPage"] == 4
    return {k: h[k][page] for k in ("FaultsActive", "FaultCmdAccepted", "FaultCmdRejected", "BusFaultFrames")}


@needs_netns
@pytest.mark.parametrize("allowed", [False, True])
def test_fault_commands_and_bus_faults_between_real_processes(tmp_path, allowed):
    """A third process on the bus sends HIL_FaultCmd frames while `hil plant` and `hil tcu` run: obeyed only with
    --allow-fault-commands, refused and counted without; a bus fault drops the plant's MECH_Speeds for 100 ms."""
    out = tmp_path / "faults"
    script = tmp_path / "sender.py"
    script.write_text(SENDER)
    allow = "--allow-fault-commands" if allowed else ""
    r = in_netns(  # the sender from before the plant starts until the run has ended, however slow either start is
        f"{sys.executable} -P {script} {GROUP} 120 & S=$!; {sys.executable} -P -m hil.cli run {QUICK} "
        f"--bus udp_multicast:{GROUP} --speed {SPEED} --rt-args '{RT}' --out {out} --no-plots {allow} "
        f"--bus-fault MECH_Speeds:drop@2.0-2.1; kill $S"
    )
    rep = json.loads((out / "report.json").read_text())
    assert rep["exit_codes"]["plant"] == 0, (r.stderr, rep["stderr"])
    page = _faults_page(out)
    rows = (out / "bus_faults.csv").read_text().splitlines()
    assert len(rows) == 1 + 10 and all(",tx,MECH_Speeds,drop," in row for row in rows[1:])  # 100 ms of a 10 ms frame
    assert page["BusFaultFrames"].max() == 10
    if allowed:  # (one command a 0.2 s over the whole run: at least one, however loaded the host)
        assert page["FaultCmdAccepted"].max() >= 1 and page["FaultCmdRejected"].max() == 0
        assert (page["FaultsActive"].astype(int) & 1).any()  # VALVE_STUCK's bit
        assert "set valve_stuck:2" in rep["stderr"].get("plant", "")
    else:
        assert page["FaultCmdRejected"].max() >= 1 and page["FaultCmdAccepted"].max() == 0
        assert not page["FaultsActive"].any()
        assert "--allow-fault-commands" in rep["stderr"].get("plant", "")


STUB_CMD = "{py} -P -m hil.cli tcu -i {{interface}} -c {{channel}} {{sync}}"
BAD_CRC = """
import sys, time, can
bus = can.Bus(interface=sys.argv[1], channel=sys.argv[2])
while True:  # TCU_ClutchCmd frames whose CRC byte never matches
    bus.send(can.Message(arbitration_id=0x100, data=bytes([0, 1, 0, 0, 0, 0]), is_extended_id=False))
    time.sleep(0.002)
"""


def _run_cmd(
    tmp_path, cmd: str, extra: str = "", scenario: str = str(QUICK)
) -> tuple[subprocess.CompletedProcess, dict]:
    out = tmp_path / "cmd"
    r = in_netns(
        f"{sys.executable} -P -m hil.cli run {scenario} --bus udp_multicast:{GROUP} --out {out} --no-plots {extra} "
        f"--tcu-cmd {shlex.quote(cmd)}"
    )
    return r, json.loads((out / "report.json").read_text())


@needs_netns
def test_tcu_cmd_runs_the_python_stub_in_synchronised_time_as_hil_run_does(tmp_path):
    """`--tcu-cmd` with the stub as any external TCU (the bus and sync mode from the placeholders): in synchronised
    time its frames equal the lockstep in-process run's byte for byte, and the verdict is the same."""
    from hil.runtime.run_spec import RunSpec
    from hil.runtime.session import run_in_virtual_time

    r, rep = _run_cmd(tmp_path, STUB_CMD.format(py=sys.executable), "--sync")
    assert r.returncode == 0 and rep["acceptance"]["passed"], (r.stderr[-2000:], rep["acceptance"])
    assert rep["tcu_cmd"]["good_frames"] > 1000 and rep["tcu_cmd"]["end"] in ("exited with 0", "stopped by SIGTERM")
    ref = run_in_virtual_time(RunSpec(QUICK, tmp_path / "virtual", plots=False, sync=True))

    def frames(path):
        lines = (path / "trace.log").read_text().splitlines()
        return [ln.split()[2].upper() for ln in lines if not ln.split()[2].upper().startswith(("3F0#", "3F1#"))]

    assert frames(tmp_path / "cmd") == frames(tmp_path / "virtual")
    assert rep["shifts"] == ref["shifts"]


@needs_netns
@pytest.mark.parametrize(
    "name, cmd, reason",
    [
        ("exits at once", "true", "the TCU command exited with 0 before the scenario ended"),
        ("never sends", "sleep 120", "the TCU command sent no frame within"),
        ("sends bad CRCs", "BAD_CRC", "none with a good E2E CRC"),
    ],
)
def test_a_broken_tcu_cmd_gets_a_failing_verdict_with_its_reason_quickly(tmp_path, name, cmd, reason):
    """Judged on the up-shift (60 s): the run stops as soon as it is clear (10 s without a good frame at most)."""
    if cmd == "BAD_CRC":
        script = tmp_path / "bad_crc.py"
        script.write_text(BAD_CRC)
        cmd = f"{sys.executable} -P {script} {{interface}} {{channel}}"
    r, rep = _run_cmd(tmp_path, cmd, scenario="upshift")
    assert r.returncode == 1 and not rep["acceptance"]["passed"]
    assert any(reason in f for f in rep["acceptance"]["failures"]), rep["acceptance"]["failures"]
    # (a plant stopped while it starts writes no statistics: no simulated duration then)
    assert rep["wall_s"] < 30.0 and (rep["duration_s"] or 0.0) < 30.0, (rep["wall_s"], rep["duration_s"])
    assert rep["tcu_cmd"]["end"]  # stopped (or gone) before the report was written
