"""The SocketCAN suite: real processes on a real vcan0, recorded and attacked with real can-utils.

Runs only with HIL_SOCKETCAN=1 and a vcan0 (`.ci/run` arranges both, in a VM where the kernel has no CAN).
HIL_SPEED sets the speed factor of the real-time processes (0.1 in the emulated VM, 1.0 on a normal host);
all assertions are about behaviour, in simulated time.
"""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from hil.analyze import analyze
from hil.buses import vcan_exists
from hil.contract import Contract

pytestmark = [
    pytest.mark.socketcan,
    pytest.mark.skipif(
        os.environ.get("HIL_SOCKETCAN") != "1" or not vcan_exists("vcan0"),
        reason="needs HIL_SOCKETCAN=1 and vcan0 (see README: SocketCAN suite)",
    ),
]
SPEED = float(os.environ.get("HIL_SPEED", "1.0"))
ART = Path(os.environ.get("HIL_ARTIFACTS", "socketcan-artifacts"))
HIL = [sys.executable, "-P", "-m", "hil.cli"]
# real-time options for the processes: extra ones from HIL_RT_ARGS (e.g. "--fifo 10 --mlockall" in the VM,
# root there), and a stall guard of 5 ms simulated (half the RX timeout): a longer stall of the whole
# machine (the emulated VM pauses for up to ~1 s) pauses simulated time in both processes alike instead
# of a race to catch up in which the faster one times the slower one out
RT = ["--speed", str(SPEED), "--max-lag-ms", str(5.0 / SPEED), *os.environ.get("HIL_RT_ARGS", "").split()]
BUS = ["-i", "socketcan", "-c", "vcan0", *RT]


@pytest.fixture(scope="module")
def art() -> Path:
    ART.mkdir(parents=True, exist_ok=True)
    return ART


def wall(sim_s: float) -> float:
    return sim_s / SPEED


class BusWatch:
    """Watches vcan0 from the test process: the plant's simulated time (HIL_Health StepCounter) and the
    TCU status, so the tests synchronise on what the processes do, not on wall-clock guesses (a Python
    start-up in the emulated VM takes ~15 s)."""

    def __init__(self) -> None:
        import can

        from hil.contract import Contract

        self.db = Contract.load().db
        self.bus = can.Bus(interface="socketcan", channel="vcan0")
        self.sim_s = -1.0
        self.tcu_fault = None
        self.tcu_last_sim = -1.0  # plant time of the last TCU_Status seen

    def poll(self, seconds: float) -> None:
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            msg = self.bus.recv(0.05)
            if msg is None:
                continue
            if msg.arbitration_id == 0x3E0 and msg.data[0] == 0:
                d = self.db.decode_message(0x3E0, msg.data, decode_choices=False)
                self.sim_s = d["StepCounter"] * d["StepSize"] / 1e6
            elif msg.arbitration_id == 0x3A0:
                self.tcu_fault = self.db.decode_message(0x3A0, msg.data, decode_choices=False)["TcuFault"]
                self.tcu_last_sim = self.sim_s

    def until(self, cond, timeout: float, what: str) -> None:
        end = time.monotonic() + timeout
        while not cond():
            if time.monotonic() > end:
                raise AssertionError(f"timed out waiting for {what} (plant at {self.sim_s:.2f} s)")
            self.poll(0.2)

    def until_sim(self, t_sim: float, timeout: float | None = None) -> None:
        self.until(lambda: self.sim_s >= t_sim, timeout or wall(t_sim) + 120, f"plant time {t_sim} s")

    def close(self) -> None:
        self.bus.shutdown()


@pytest.fixture
def watch():
    w = BusWatch()
    yield w
    w.close()


def start(args, out: Path | None = None):
    f = open(out, "w") if out else subprocess.DEVNULL
    return subprocess.Popen(args, stdout=f, stderr=subprocess.PIPE, text=True)


def stop(p, sig=signal.SIGTERM, timeout=30):
    if p.poll() is None:
        p.send_signal(sig)
    try:
        p.wait(timeout=timeout)
    except subprocess.TimeoutExpired:
        p.kill()
        p.wait()
    return p.returncode


def decode_lines(path: Path):
    """Decode a candump log with its times as plant (simulated) times, as `hil analyze --speed` reads them."""
    from hil.analyze import read_in_sim_time
    from hil.contract import Contract
    from hil.trace_reader import decode_trace

    contract = Contract.load()
    trace, _pauses = read_in_sim_time(path, contract, SPEED)
    return decode_trace(contract, trace)


def test_upshift_two_processes_recorded_by_candump(art):
    log = art / "upshift_candump.log"
    dump = start(["candump", "-L", "vcan0"], log)
    time.sleep(0.5)
    tcu = start(HIL + ["tcu", *BUS, "--stats-json", str(art / "tcu.json")])
    plant = start(HIL + ["plant", *BUS, "--scenario", "upshift", "--stats-json", str(art / "plant.json")])
    try:
        plant.wait(timeout=wall(70) + 60)
    finally:
        stop(tcu)
        time.sleep(0.3)
        stop(dump)
    assert plant.returncode == 0, plant.stderr.read()
    res = analyze(str(log), speed=SPEED)
    (art / "upshift_analysis.json").write_text(json.dumps(res, indent=2, default=str))
    done = [(s["from_gear"], s["to_gear"]) for s in res["shifts"] if s["completed"]]
    assert done == [(str(g), str(g + 1)) for g in range(1, 7)]
    assert res["e2e_errors"] == 0
    assert res["timeouts"] == 0
    for name in ("plant.json", "tcu.json"):
        assert json.loads((art / name).read_text())["kernel_rx_drops"] == 0, name
    # the contract is readable by standard tools: `cantools decode` (candump screen format on stdin)
    # decodes the recorded traffic; done afterwards so it does not load the emulated CPU during the run
    screen = []
    for line in log.read_text().splitlines()[:3000]:
        _ts, chan, frame = line.split()
        ident, _, data = frame.partition("#")
        screen.append(
            f"  {chan}  {ident}   [{len(data) // 2}]  " + " ".join(data[i : i + 2] for i in range(0, len(data), 2))
        )
    r = subprocess.run(
        ["cantools", "decode", "--single-line", "dbc/dct.dbc"],
        input="\n".join(screen) + "\n",
        capture_output=True,
        text=True,
        timeout=600,
    )
    (art / "upshift_cantools_decode.txt").write_text(r.stdout)
    assert r.returncode == 0
    for name in ("TCU_ClutchCmd(", "MECH_Clutch(", "TCU_Status(", "HIL_Health("):
        assert name in r.stdout
    assert "Unknown frame" not in r.stdout


def test_cantools_monitor_reads_the_recorded_traffic(art):
    """`cantools monitor` (a curses UI: on a pty from `script`, quit with its 'q' key) on the up-shift
    traffic, replayed onto vcan0 by `canplayer` (live, it would take CPU from the real-time run in the VM)."""
    log = art / "upshift_candump.log"
    assert log.exists(), "needs the up-shift test's candump log (run the whole suite)"
    excerpt = art / "monitor_replay.log"
    excerpt.write_text("".join(log.open().readlines()[20000:23000]))
    mon_log = art / "cantools_monitor.txt"
    mon = subprocess.Popen(
        ["script", "-qec", "stty rows 40 cols 200; exec cantools monitor -s -i socketcan -c vcan0 dbc/dct.dbc"]
        + ["/dev/null"],
        stdin=subprocess.PIPE,
        stdout=open(mon_log, "w"),
        stderr=subprocess.STDOUT,
        env={**os.environ, "TERM": "xterm"},
    )
    deadline = time.monotonic() + 180
    while "Received" not in mon_log.read_text(errors="replace"):  # up and listening
        assert mon.poll() is None and time.monotonic() < deadline, mon_log.read_text(errors="replace")
        time.sleep(1)
    subprocess.run(["canplayer", "-t", "-g", "2", "-I", str(excerpt)], check=True, timeout=300)
    time.sleep(3)
    mon.stdin.write(b"q")
    mon.stdin.close()
    assert mon.wait(timeout=120) == 0
    # curses redraws in place: a terminal emulator (pyte) renders the last screen before the exit
    import pyte

    raw = mon_log.read_bytes()
    raw = raw[: raw.rfind(b"\x1b[?1049l")] if b"\x1b[?1049l" in raw else raw  # leaving the alternate screen
    term = pyte.Screen(200, 40)
    pyte.ByteStream(term).feed(raw)
    screen = "\n".join(term.display)
    (art / "cantools_monitor_screen.txt").write_text(screen)
    received, discarded, errors = map(
        int, re.search(r"Received: (\d+), Discarded: (\d+), Errors: (\d+)", screen).groups()
    )
    assert received > 100 and discarded == 0 and errors == 0  # (the emulated VM drops some of the replay)
    for name in Contract.load().messages:  # every message of the contract, shown decoded with its signals
        assert f"{name}(" in screen or f"{name} ::" in screen, name
    assert "undecoded" not in screen


def test_killed_tcu_opens_clutches_and_restart_recovers(art, watch):
    stats = art / "kill_tcu_plant_stats.json"
    log = art / "kill_tcu.log"
    dump = start(["candump", "-L", "vcan0"], log)
    tcu = start(HIL + ["tcu", *BUS])
    plant = start(HIL + ["plant", *BUS, "--scenario", "upshift", "--duration", "60", "--stats-json", str(stats)])
    tcu2 = None
    try:
        watch.until_sim(4.3)  # mid 1->2 shift
        tcu.send_signal(signal.SIGKILL)
        tcu.wait()
        watch.until_sim(5.0)  # timed out and drained
        t_restart = watch.sim_s
        tcu2 = start(HIL + ["tcu", *BUS])
        # the new TCU takes a Python start-up (~20 s in the emulated VM) to appear on the bus
        watch.until(lambda: watch.tcu_last_sim > t_restart, wall(5.0) + 180, "the restarted TCU on the bus")
        t_back = watch.tcu_last_sim
        watch.until_sim(t_back + 3.0)
        assert plant.poll() is None  # the plant kept running through the loss of its controller
        assert stop(plant) == 0  # SIGTERM: statistics written, clean exit
    finally:
        for p in (plant, tcu2, dump):
            if p is not None:
                stop(p)
    st = json.loads(stats.read_text())
    assert st["steps"] >= (t_back + 3.0) * 1000
    events = [name for _, name in st["timeout_events"]]
    assert "TCU_ClutchCmd" in events
    dec = decode_lines(log)
    truth, health = dec["HIL_Truth"], dec["HIL_Health"]
    t_kill = next(t for t, name in st["timeout_events"] if name == "TCU_ClutchCmd")
    # both clutches open within the documented time: timeout (10 ms) + drain (< 0.3 s); plant times are sim
    sim_t = truth["t"] - truth["t"][0]
    after = (sim_t > t_kill + 0.3) & (sim_t < t_back - 0.2)
    assert after.any() and (truth["T_C1_Cap"][after] == 0).all() and (truth["T_C2_Cap"][after] == 0).all()
    flags = health["FaultFlags"]
    assert (flags[~(flags != flags)] > 0).any()  # the fault is reported in the health frame
    # recovery without restarting the plant: clutch capacity again and the car driven on
    late = sim_t > t_back + 1.0
    assert (truth["T_C1_Cap"][late] + truth["T_C2_Cap"][late] > 50).any()


def test_killed_plant_tcu_reports_fault_and_commands_failsafe(art, watch):
    log = art / "kill_plant.log"
    dump = start(["candump", "-L", "vcan0"], log)
    tcu = start(HIL + ["tcu", *BUS])
    plant = start(HIL + ["plant", *BUS, "--scenario", "upshift"])
    watch.until_sim(3.5)
    plant.send_signal(signal.SIGKILL)
    plant.wait()
    watch.until(lambda: watch.tcu_fault == 1, 120, "TCU fault RX_TIMEOUT")
    watch.poll(wall(0.2))
    assert tcu.poll() is None  # still alive
    stop(tcu)
    stop(dump)
    dec = decode_lines(log)
    st, cmd = dec["TCU_Status"], dec["TCU_ClutchCmd"]
    assert (st["TcuFault"][-5:] == 1).all()  # RX_TIMEOUT
    assert (cmd["S_CCV1"][-5:] == -1).all() and (cmd["S_CCV2"][-5:] == -1).all()


def test_bad_frames_and_flood_are_rejected_and_counted(art, watch):
    stats = art / "flood_plant.json"
    plant = start(HIL + ["plant", *BUS, "--scenario", "idle", "--duration", "6", "--stats-json", str(stats)])
    tcu = start(HIL + ["tcu", *BUS])
    watch.until_sim(1.5)
    sends = [
        "100#000000000000",  # TCU_ClutchCmd with a wrong CRC
        "100#00000000",  # wrong DLC
        "7FF#DEADBEEF",  # unknown ID
        "100#R",  # remote frame
    ]
    for frame in sends:
        subprocess.run(["cansend", "vcan0", frame], check=True)
    flood = subprocess.run(["cangen", "vcan0", "-g", "1", "-n", "300", "-I", "r", "-L", "r", "-D", "r"], check=True)
    assert flood.returncode == 0
    subprocess.run(["cangen", "vcan0", "-g", "1", "-n", "100", "-I", "100", "-L", "6", "-D", "r"], check=True)
    plant.wait(timeout=wall(6) + 60)
    stop(tcu)
    st = json.loads(stats.read_text())
    rej = st["rejects"]
    assert rej["wrong_dlc"] >= 1 and rej["unknown_id"] >= 1 and rej["remote_or_error"] >= 1
    # none of the frames was lost in the kernel (the receive buffer is enlarged for bursts like this one)
    assert st["kernel_rx_drops"] == 0
    # the 101 forged TCU_ClutchCmd frames (cansend's, cangen's 100 random payloads) fail E2E: a random payload
    # passes the CRC-8 with p = 1/256 and then the counter check, unless its counter is a valid next one
    e2e = rej["wrongcrc"] + rej["wrongsequence"] + rej["repeated"]
    assert rej["wrongcrc"] >= 95 and e2e >= 100
    assert st["steps"] == 6000  # kept its fixed step through the flood
    # the valid TCU commands kept driving the plant (creep at idle, ~25 Nm): no garbage frame closed a clutch
    assert st["last_outputs"]["T_C1_Cap"] < 60.0 and st["last_outputs"]["T_C2_Cap"] == 0.0
    assert st["timeouts"] == 0


def test_sigterm_on_hil_run_leaves_complete_trace_and_no_strays(art, watch):
    out = art / "sigterm_run"
    p = subprocess.Popen(
        HIL
        + ["run", "upshift", "--bus", "socketcan:vcan0", "--speed", str(SPEED), "--rt-args", " ".join(RT[2:])]
        + ["--out", str(out), "--no-plots"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    watch.until_sim(2.0)
    p.send_signal(signal.SIGTERM)
    p.wait(timeout=120)
    text = (out / "trace.log").read_text()
    assert text.endswith("\n") and text.count("\n") > 100
    rep = json.loads((out / "report.json").read_text())
    assert rep["interrupted"] == "Terminated"
    left = subprocess.run(["pgrep", "-f", "hil.cli (plant|tcu)"], capture_output=True, text=True)
    assert left.stdout.strip() == ""
