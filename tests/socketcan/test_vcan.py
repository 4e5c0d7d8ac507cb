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

import numpy as np
import pytest

from hil.analysis.analyze import analyze
from hil.can.buses import vcan_exists
from hil.can.contract import Contract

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
# Synchronised time (--sync) for every test but one: the plant steps only when the TCU has finished the step
# before, so the verdicts do not depend on how fast or busy the (emulated) machine is. The sync timeout is a
# wall-clock margin for detecting a dead partner only: 3 s, 3.5x the longest stall of the emulated VM seen
# (0.85 s); the killed-process tests wait it out once. --speed and the stall guard matter only where a node
# runs free (after its partner is lost, and in the one free-running test).
SYNC = ["--sync", "--sync-timeout", "3", *os.environ.get("HIL_SYNC_ARGS", "").split()]
RT = ["--speed", str(SPEED), "--max-lag-ms", str(5.0 / SPEED), *os.environ.get("HIL_RT_ARGS", "").split()]
BUS = ["-i", "socketcan", "-c", "vcan0", *RT]
SBUS = [*BUS, *SYNC]


def c_tcu_library() -> Path:
    from hil.tools.firmware_build import build_firmware

    return build_firmware().library


def c_tcu() -> list[str]:
    """The C reference TCU's SocketCAN binary in synchronised time: it starts in milliseconds where `hil tcu`
    takes ~30 s of the emulated CPU (the Python stub's own sync runs: over udp_multicast). It blocks in poll()
    between steps instead of polling the bus (the plant's --sync-spin-ms): its answer is ready in microseconds,
    and a vCPU spinning for it took an emulated CPU from the plant, candump and cantools for the whole run."""
    from hil.tools.firmware_build import build_firmware

    binary = build_firmware().binary  # built on the host by scripts/socketcan-suite (gcc is slow in TCG)
    return [str(binary), "--can", "vcan0", "--speed", str(SPEED), "--sync", "--sync-timeout", "3"]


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

        from hil.can.contract import Contract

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


# candump's socket buffer: 16 MiB (SO_RCVBUFFORCE, root in the VM) holds the whole quick up-shift's ~7000 frames.
# With the default (~200 kB, a few hundred frames) an emulated CPU shared with a spinning plant, the TCU and
# cantools monitor starved candump long enough for the kernel to drop frames from its queue (CI: 6 of 6861).
CANDUMP = ["candump", "-L", "-r", str(16 << 20), "vcan0"]


def record(log: Path):
    return start(CANDUMP, log)


def stop_recording(dump, log: Path, quiet_s: float = 1.5, limit_s: float = 120.0) -> None:
    """Stop candump once it has caught up: SIGTERM ends its loop with frames still queued on its socket, so wait
    until its log has not grown for quiet_s (it writes in stdio blocks while it drains, nothing when idle)."""
    end, last, since = time.monotonic() + limit_s, -1, time.monotonic()
    while time.monotonic() < end and dump.poll() is None:
        size = log.stat().st_size
        if size != last:
            last, since = size, time.monotonic()
        elif time.monotonic() - since >= quiet_s:
            break
        time.sleep(0.1)
    stop(dump)


def decode_lines(path: Path):
    """Decode a candump log with its times as plant (simulated) times, as `hil analyze --speed` reads them."""
    from hil.analysis.analyze import read_in_sim_time
    from hil.can.contract import Contract
    from hil.traces.reader import decode_trace

    contract = Contract.load()
    trace, _pauses = read_in_sim_time(path, contract, SPEED)
    return decode_trace(contract, trace)


def frames_without_sync(path: Path) -> list[str]:
    """`ID#DATA` of every frame in a candump -l/-L log, in order, without the sync pair (0x3F0, 0x3F1)."""
    out = []
    for line in path.read_text().splitlines():
        frame = line.split()[2].upper()
        if not frame.startswith(("3F0#", "3F1#")):
            out.append(frame)
    return out


QUICK = "tests/data/quick_upshift.toml"  # launch and the 1->2 shift (requested at 2.49 s, done 0.49 s later)
SYNC_UPSHIFT_S = 3.5


class Monitor:
    """`cantools monitor` (a curses UI) on a pty from `script`, quit with its 'q' key; pyte renders its screen."""

    def __init__(self, log: Path) -> None:
        self.log = log
        self.proc = subprocess.Popen(
            ["script", "-qec", "stty rows 40 cols 200; exec cantools monitor -s -i socketcan -c vcan0 dbc/dct.dbc"]
            + ["/dev/null"],
            stdin=subprocess.PIPE,
            stdout=open(log, "w"),
            stderr=subprocess.STDOUT,
            # TERM=screen: xterm's terminfo has REP (repeat a character), which pyte does not render
            env={**os.environ, "TERM": "screen", "PYTHONPATH": str(Path(__file__).parent / "no_mdf")},
        )

    def wait_listening(self, timeout: float = 300) -> None:
        deadline = time.monotonic() + timeout
        while "Received" not in self.log.read_text(errors="replace"):  # up and listening
            assert self.proc.poll() is None and time.monotonic() < deadline, self.log.read_text(errors="replace")
            time.sleep(0.5)

    def drawn_text(self) -> str:
        raw = self.log.read_bytes()
        return re.sub(rb"\x1b(\[[0-9;?]*[ -/]*[@-~]|[()][0-9A-Za-z]|[=>78])", b"", raw).decode(errors="replace")

    def wait_drawn(self, signals: dict[str, list[str]], timeout: float = 600) -> None:
        """Until every message has one of its signals drawn decoded: then it has seen them all and may quit (its
        curses redraws take an emulated CPU from the processes under test for as long as it runs)."""
        deadline = time.monotonic() + timeout
        while True:
            drawn = self.drawn_text()
            missing = [m for m, sigs in signals.items() if not any(f"{sig}: " in drawn for sig in sigs)]
            if not missing:
                return
            assert self.proc.poll() is None and time.monotonic() < deadline, f"never drawn: {missing}"
            time.sleep(1.0)

    def quit(self) -> tuple[str, str]:
        """Quit; returns the last screen (rendered by pyte) and all it drew, escape sequences removed.

        curses redraws in place, inserting lines and rewriting only what changed, and pyte does not always
        follow (a line inserted over a similar one stays mixed): the header line is reliable on the screen,
        the decoded signals are checked in what was drawn."""
        import pyte

        self.proc.stdin.write(b"q")
        self.proc.stdin.close()
        assert self.proc.wait(timeout=120) == 0
        raw = self.log.read_bytes()
        raw = raw[: raw.rfind(b"\x1b[?1049l")] if b"\x1b[?1049l" in raw else raw  # leaving the alternate screen
        term = pyte.Screen(200, 40)
        pyte.ByteStream(term).feed(raw)
        drawn = re.sub(rb"\x1b(\[[0-9;?]*[ -/]*[@-~]|[()][0-9A-Za-z]|[=>78])", b"", raw).decode(errors="replace")
        return "\n".join(term.display), drawn


def test_sync_upshift_c_tcu_binary_equals_its_in_process_library(art):
    """Firmware in the loop, unchanged: `hil plant --sync` and the C reference TCU's SocketCAN binary (the same
    application objects as the in-process library, linked with the SocketCAN HAL, speaking the sync protocol in
    C) on vcan0, recorded by `candump -L` and watched live by `cantools monitor`. Every frame but the sync pair and
    HIL_Health (whose timing page differs between a bus and memory) equals the in-process lockstep run with the
    library, in order and payload; the same KPIs from `hil analyze`; every message of the contract decoded by
    cantools. (The Python stub's synchronised run on a real multi-process bus equals its lockstep run too:
    tests/test_two_processes.py, over udp_multicast; here it runs in the killed-TCU and SIGTERM tests.)"""
    # every message of the contract, with its own signals (not its CRC and counter); HIL_FaultCmd only comes from
    # test automation, not a node of this run
    signals = {
        name: [sig.name for sig in spec.signals if not sig.name.startswith(name)]
        for name, spec in Contract.load().messages.items()
        if "TESTER" not in spec.senders
    }
    log = art / "sync_upshift_candump.log"
    ref = art / "sync_upshift_virtual"
    dump = record(log)
    monitor = Monitor(art / "cantools_monitor.txt")
    plant = start(HIL + ["plant", *SBUS, "--scenario", QUICK] + ["--stats-json", str(art / "sync_plant.json")])
    tcu = None
    try:
        monitor.wait_listening()
        tcu = start([*c_tcu(), "--stats-json", str(art / "sync_tcu.json")])
        monitor.wait_drawn(signals)
        screen, drawn = monitor.quit()
        assert plant.wait(timeout=900) == 0, plant.stderr.read()
        assert tcu.wait(timeout=60) == 0, tcu.stderr.read()  # the plant's END step ends it cleanly
    finally:
        for p in (plant, tcu, monitor.proc):
            if p is not None:
                stop(p)
        stop_recording(dump, log)
    # the reference on this machine, in this process: a plant computed on another CPU model (the host's) differs in
    # the last bit of libm's results (FMA or not), and a quantised signal can flip
    from hil.runtime.run_spec import RunSpec
    from hil.runtime.session import run_in_virtual_time

    run_in_virtual_time(RunSpec(QUICK, ref, plots=False, sync=True, tcu_lib=c_tcu_library()))
    skip = ("3F0#", "3F1#", "3E0#")
    got, want = _frames_without(log, skip), _frames_without(ref / "trace.log", skip)
    first = next((i for i, (a, b) in enumerate(zip(got, want)) if a != b), None)
    assert first is None, f"frame {first}: {got[first]} on vcan0, {want[first]} in-process"
    assert len(got) == len(want) > 6000, f"{len(got)} frames on vcan0, {len(want)} in-process"
    res = analyze(str(log))
    (art / "sync_upshift_analysis.json").write_text(json.dumps(res, indent=2, default=str))
    assert res["bus_pauses"]["sync"]["steps"] == SYNC_UPSHIFT_S * 1000
    assert res["shifts"] == json.loads((ref / "report.json").read_text())["shifts"]
    assert [(s["from_gear"], s["to_gear"], s["completed"]) for s in res["shifts"]] == [("1", "2", True)]
    assert res["e2e_errors"] == 0 and res["timeouts"] == 0
    pl = json.loads((art / "sync_plant.json").read_text())
    assert pl["kernel_rx_drops"] == 0 and pl["sync_lost"] == 0 and pl["sync_steps"] == SYNC_UPSHIFT_S * 1000
    c = json.loads((art / "sync_tcu.json").read_text())
    assert c["sync_lost"] == 0 and c["sync_steps"] == SYNC_UPSHIFT_S * 1000 and c["steps"] == SYNC_UPSHIFT_S * 500
    assert c["rej_crc"] == c["rej_dlc"] == c["rej_sequence"] == c["rej_sync"] == c["send_errors"] == 0, c
    # cantools monitor: every message of the contract shown decoded with its signals, nothing discarded
    (art / "cantools_monitor_screen.txt").write_text(screen)
    received, discarded, errors = map(
        int, re.search(r"Received: (\d+), Discarded: (\d+), Errors: (\d+)", screen).groups()
    )
    assert received > 100 and discarded == 0 and errors == 0  # (under emulation it may not read them all)
    (art / "cantools_monitor_drawn.txt").write_text(drawn)
    for name, own in signals.items():  # every message decoded, with its own signals named
        assert any(f"{sig}: " in drawn for sig in own), name
    assert "undecoded" not in drawn
    # `cantools decode` (candump screen format on stdin) decodes the recorded traffic: the first 300 frames (60 ms)
    # hold each message of 20 ms cycle or faster (cantools monitor above has shown every message decoded)
    screen_lines = []
    for line in log.read_text().splitlines()[:300]:
        _ts, chan, frame = line.split()
        ident, _, data = frame.partition("#")
        screen_lines.append(
            f"  {chan}  {ident}   [{len(data) // 2}]  " + " ".join(data[i : i + 2] for i in range(0, len(data), 2))
        )
    r = subprocess.run(
        ["cantools", "decode", "--single-line", "dbc/dct.dbc"],
        input="\n".join(screen_lines) + "\n",
        capture_output=True,
        text=True,
        timeout=600,
        env={**os.environ, "PYTHONPATH": str(Path(__file__).parent / "no_mdf")},
    )
    (art / "upshift_cantools_decode.txt").write_text(r.stdout)
    assert r.returncode == 0
    for name in ("TCU_ClutchCmd(", "MECH_Clutch(", "TCU_Status(", "HIL_Health(", "HIL_SyncStep(", "HIL_SyncAck("):
        assert name in r.stdout
    assert "Unknown frame" not in r.stdout


def test_killed_tcu_in_sync_mode_fail_safe_then_rejoin(art, watch):
    """SIGKILL the TCU (the C binary) mid-run: the plant loses it after the sync timeout, runs free so that its RX
    timeout drains both clutches (fail-safe, FaultFlags), and takes a restarted TCU back into lockstep, which
    re-engages from the plant's state."""
    stats = art / "kill_tcu_plant_stats.json"
    log = art / "kill_tcu.log"
    dump = record(log)
    tcu = start(c_tcu())
    plant = start(HIL + ["plant", *SBUS, "--scenario", "upshift", "--duration", "60", "--stats-json", str(stats)])
    tcu2 = None
    try:
        watch.until_sim(1.0)  # launching in 1st
        tcu.send_signal(signal.SIGKILL)
        tcu.wait()
        # lost after the sync timeout; then free-running, the RX timeout (10 ms) and the drain (< 0.3 s), and a
        # stretch with both clutches open before the restart that the checks below read (with 0.5 s, a restarted
        # TCU that joined within 0.2 s, on a fast machine, left them no sample)
        watch.until_sim(watch.sim_s + 1.0, timeout=120)
        t_restart = watch.sim_s
        tcu2 = start(c_tcu())
        watch.until(lambda: watch.tcu_last_sim > t_restart, 180, "the restarted TCU on the bus")
        t_back = watch.tcu_last_sim
        watch.until_sim(t_back + 1.5, timeout=300)
        assert plant.poll() is None  # the plant kept running through the loss of its controller
        assert stop(plant) == 0  # SIGTERM: statistics written, clean exit
        assert tcu2.wait(timeout=60) == 0  # the END step ends the restarted TCU
    finally:
        for p in (plant, tcu2):
            if p is not None:
                stop(p)
        stop_recording(dump, log)
    st = json.loads(stats.read_text())
    assert st["sync_lost"] == 1 and st["sync_joins"] == 2
    events = [name for _, name in st["timeout_events"]]
    assert "TCU_ClutchCmd" in events
    t_kill = next(t for t, name in st["timeout_events"] if name == "TCU_ClutchCmd")
    dec = decode_lines(log)
    truth, health = dec["HIL_Truth"], dec["HIL_Health"]
    # both clutches open within the documented time: timeout (10 ms) + drain (< 0.3 s); plant times are sim
    sim_t = truth["t"]
    after = (sim_t > t_kill + 0.3) & (sim_t < t_back - 0.2)
    assert after.any() and (truth["T_C1_Cap"][after] == 0).all() and (truth["T_C2_Cap"][after] == 0).all()
    flags = health["FaultFlags"][np.isfinite(health["FaultFlags"])].astype(int)
    assert (flags & 1).any() and (flags & 16).any()  # TCU_ClutchCmd timed out; sync participant lost
    # recovery without restarting the plant: clutch capacity again and the car driven on
    late = sim_t > t_back + 1.0
    assert (truth["T_C1_Cap"][late] + truth["T_C2_Cap"][late] > 50).any()


def test_killed_plant_in_sync_mode_tcu_reports_fault_and_commands_failsafe(art, watch):
    """SIGKILL the plant: the C TCU loses its sync master, runs free on its own clock, and its RX timeouts give
    TcuFault RX_TIMEOUT with both clutches drained, as the README's fail-safe says."""
    log = art / "kill_plant.log"
    dump = record(log)
    tcu = start(c_tcu())
    plant = start(HIL + ["plant", *SBUS, "--scenario", "upshift"])
    watch.until_sim(0.5)
    plant.send_signal(signal.SIGKILL)
    plant.wait()
    watch.until(lambda: watch.tcu_fault == 1, 120, "TCU fault RX_TIMEOUT")
    watch.poll(wall(0.2))
    assert tcu.poll() is None  # still alive, running free on its own clock
    stop(tcu)
    stop_recording(dump, log)
    text = tcu.stderr.read()
    assert "sync master silent" in text, text
    dec = decode_lines(log)
    st, cmd = dec["TCU_Status"], dec["TCU_ClutchCmd"]
    assert (st["TcuFault"][-5:] == 1).all()  # RX_TIMEOUT
    assert (cmd["S_CCV1"][-5:] == -1).all() and (cmd["S_CCV2"][-5:] == -1).all()


def test_bad_frames_and_flood_are_rejected_and_counted(art, watch):
    stats = art / "flood_plant.json"
    plant = start(HIL + ["plant", *SBUS, "--scenario", "idle", "--duration", "2", "--stats-json", str(stats)])
    tcu = start(c_tcu())
    watch.until_sim(1.0)
    sends = [
        "100#000000000000",  # TCU_ClutchCmd with a wrong CRC
        "100#00000000",  # wrong DLC
        "7FF#DEADBEEF",  # unknown ID
        "100#R",  # remote frame
        "3F1#0000000000000000",  # HIL_SyncAck with a wrong CRC: refused, the step still waits for the TCU
    ]
    for frame in sends:
        subprocess.run(["cansend", "vcan0", frame], check=True)
    subprocess.run(["cangen", "vcan0", "-g", "1", "-n", "300", "-I", "r", "-L", "r", "-D", "r"], check=True)
    subprocess.run(["cangen", "vcan0", "-g", "1", "-n", "100", "-I", "100", "-L", "6", "-D", "r"], check=True)
    assert plant.wait(timeout=600) == 0
    assert tcu.wait(timeout=60) == 0
    st = json.loads(stats.read_text())
    rej = st["rejects"]
    assert rej["wrong_dlc"] >= 1 and rej["unknown_id"] >= 1 and rej["remote_or_error"] >= 1
    # none of the frames was lost in the kernel (the receive buffer is enlarged for bursts like this one)
    assert st["kernel_rx_drops"] == 0
    # the 102 forged frames with a CRC (cansend's two, cangen's 100 random TCU_ClutchCmd payloads) fail E2E: a
    # random payload passes the CRC-8 with p = 1/256 and then the counter check, unless its counter is a valid one
    e2e = rej["wrongcrc"] + rej["wrongsequence"] + rej["repeated"]
    assert rej["wrongcrc"] >= 96 and e2e >= 101
    assert st["steps"] == 2000 and st["sync_steps"] == 2000 and st["sync_lost"] == 0  # lockstep throughout
    # the valid TCU commands kept driving the plant (creep at idle, ~25 Nm): no garbage frame closed a clutch
    assert st["last_outputs"]["T_C1_Cap"] < 60.0 and st["last_outputs"]["T_C2_Cap"] == 0.0
    assert st["timeouts"] == 0


def test_sigterm_on_hil_run_sync_leaves_complete_trace_and_no_strays(art, watch):
    out = art / "sigterm_run"
    p = subprocess.Popen(
        HIL
        + ["run", "upshift", "--bus", "socketcan:vcan0", "--sync", "--rt-args", " ".join([*RT[2:], *SYNC[1:]])]
        + ["--out", str(out), "--no-plots"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    watch.until_sim(0.5)
    p.send_signal(signal.SIGTERM)
    p.wait(timeout=120)
    text = (out / "trace.log").read_text()
    assert text.endswith("\n") and text.count("\n") > 100
    rep = json.loads((out / "report.json").read_text())
    assert rep["interrupted"] == "Terminated"
    assert rep["exit_codes"] == {"tcu": 0, "plant": 0}, rep["stderr"]  # the plant's END step ended the TCU
    left = subprocess.run(["pgrep", "-f", "hil.cli (plant|tcu)"], capture_output=True, text=True)
    assert left.stdout.strip() == ""


def _frames_without(path: Path, skip: tuple[str, ...]) -> list[str]:
    return [ln.split()[2].upper() for ln in path.read_text().splitlines() if not ln.split()[2].upper().startswith(skip)]


def test_free_running_c_tcu_on_vcan0_single_shift(art):
    """The one free-running test in the VM, as a bench runs it: `hil run --tcu c` on vcan0, the plant at HIL_SPEED
    on its clock and the C binary on its own CLOCK_MONOTONIC task (clock_nanosleep to absolute deadlines), scaled
    to the same speed. Margins: at speed 0.2 a stall of one process alone must exceed ~40 ms of wall time (RX
    timeout 10 ms less a 2 ms cycle, / 0.2) to time the other out, and the plant's stall guard pauses it for longer
    stalls of the whole VM. A busier host can still exceed that, so the verdict is on what load cannot change: the
    shift is done when nothing timed out, no frame fails E2E, and every timeout is counted and reported. (The
    Python stub free-running: tests/test_two_processes.py, at speed 1.)"""
    out = art / "c_free"
    r = subprocess.run(
        HIL
        + ["run", QUICK, "--bus", "socketcan:vcan0", "--speed", str(SPEED), "--tcu", "c"]
        + ["--rt-args", " ".join(RT[2:]), "--out", str(out), "--no-plots"],
        capture_output=True,
        text=True,
        timeout=wall(3.5) + 300,
    )
    rep = json.loads((out / "report.json").read_text())
    assert rep["exit_codes"]["plant"] == 0, rep.get("stderr")
    assert rep["e2e_errors"] == 0
    plant_st = rep["plant_stats"]
    assert plant_st["steps"] == 3500 and plant_st["kernel_rx_drops"] == 0
    assert len(plant_st["timeout_events"]) == min(plant_st["timeouts"], 50)  # each counted where it happened
    assert rep["tcu_cmd"]["good_frames"] == rep["tcu_cmd"]["frames"] > 1000  # the binary ran, every frame protected
    if rep["timeouts"] == 0 and plant_st["stalls"] == 0:  # both clocks ran through: the launch and the shift done
        shifts = [(s["from_gear"], s["to_gear"], s["completed"]) for s in rep["shifts"]]
        assert ("1", "2", True) in shifts and r.returncode == 0, (shifts, rep["acceptance"])
    elif rep["timeouts"]:  # a stall past the margin fails it, and it is named
        assert r.returncode == 1 and any(f.startswith("timeouts:") for f in rep["acceptance"]["failures"])
    # else: the plant paused its clock for stalls of the (emulated, loaded) VM while the TCU's ran on (seen: 465
    # stalls, one of 1.3 s, and the car not yet at the 1->2 speed at 3.5 s): counted in its statistics, as above
