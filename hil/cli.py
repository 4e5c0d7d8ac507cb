"""Command line: `hil run | plant | tcu | analyze | vcan | bench`."""

from __future__ import annotations

import argparse
import json
import os
import shlex
import subprocess
import sys
from pathlib import Path

# `import can` pulls in python-can's optional MF4 support, and with it asammdf, pandas and sympy: 1 s of
# start-up here, ~25 s in the emulated VM, for every plant and TCU process. Nothing in the CLI logs MF4
# through python-can (hil.export imports asammdf itself), so python-can is told it is not installed.
sys.modules.setdefault("asammdf", None)  # type: ignore[arg-type]
# numpy's OpenBLAS keeps a worker thread per core spinning after each call (one np.polyfit at start-up):
# on a 2-core machine that is the other node's core. The models make no large linear-algebra calls.
for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import can
import can.cli

from plant.params import ParameterError

from .buses import BusError
from .contract import ContractError
from .runners import Terminated
from .sync import SyncError

SET_HELP = (
    "change one plant parameter, e.g. clutch.touch_point_m=0.0015 (repeatable; TOML value syntax; checked like "
    "the parameter file)"
)
SCENARIO_DIR = Path(__file__).resolve().parent.parent / "plant" / "scenarios"


def list_scenarios() -> list[str]:
    """The scenario names, without importing plant.scenario (numpy: seconds of start-up in the emulated VM,
    which `hil tcu` does not need)."""
    return sorted(p.stem for p in SCENARIO_DIR.glob("*.toml"))


def _user_errors() -> dict[type, str | None]:
    """Errors the user can cause, with a hint each; the heavier modules are imported only when one is raised."""
    from plant.scenario import ScenarioError

    from .trace_reader import TraceError

    return {
        BusError: "see `hil vcan up`, or use --bus virtual",
        ContractError: "check the file with `cantools dump dbc/dct.dbc`",
        ScenarioError: f"scenarios: {', '.join(list_scenarios())} or a path to a TOML file",
        ParameterError: "parameter files live in plant/params/ (detailed, ideal)",
        TraceError: "give a candump -l log (.log, .gz) or an ASC/BLF/TRC file",
        SyncError: None,
        FileNotFoundError: None,
        can.CanError: None,
        subprocess.CalledProcessError: None,
    }


def _rt_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--speed", type=float, default=1.0, help="simulated seconds per wall second (default 1.0)")
    p.add_argument("--dt-us", type=int, default=1000, help="fixed step in microseconds (default 1000)")
    p.add_argument("--dbc", default=None, help="DBC file (default dbc/dct.dbc)")
    p.add_argument("--fifo", type=int, default=0, metavar="PRIO", help="SCHED_FIFO priority (needs root)")
    p.add_argument("--mlockall", action="store_true", help="lock memory (needs root or RLIMIT_MEMLOCK)")
    p.add_argument("--timer-slack-ns", type=int, default=0, help="PR_SET_TIMERSLACK, e.g. 1")
    p.add_argument("--spin-us", type=int, default=0, help="busy-wait this long before each deadline")
    p.add_argument(
        "--cpus",
        type=_cpu_list,
        default=(),
        metavar="LIST",
        help="pin the process to these CPUs, taskset -c syntax (e.g. 1 or 2-3): plant and TCU on one CPU stall alike",
    )
    p.add_argument(
        "--max-lag-ms",
        type=float,
        default=0.0,
        help="re-anchor the schedule after a stall of more than this many wall ms (default 0: always catch up)",
    )
    p.add_argument("--duration", type=float, default=None, help="stop after this many simulated seconds")
    p.add_argument(
        "--sync",
        action="store_true",
        help="synchronised time: the plant is the time master and the TCU runs one step per plant step "
        "(HIL_SyncStep/HIL_SyncAck; README: Synchronised time); default: free-running real time",
    )
    p.add_argument("--sync-timeout", type=float, default=5.0, help="wall s a silent sync partner is lost after")
    p.add_argument("--sync-join-timeout", type=float, default=120.0, help="wall s to wait for the first sync partner")
    p.add_argument(
        "--sync-spin-ms",
        type=float,
        default=0.0,
        help="poll the bus this long before blocking in each sync wait (where wake-ups are slow, e.g. an emulated VM)",
    )
    p.add_argument("--stats-json", default=None, help="write node statistics here on exit")
    can.cli.add_bus_arguments(p)


def _cpu_list(text: str) -> tuple[int, ...]:
    from .runners import parse_cpu_list

    try:
        return parse_cpu_list(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(f"{text!r}: {exc} (use e.g. 1, 0,2 or 2-3)") from None


def _node_main(args: argparse.Namespace, role: str) -> int:
    from .buses import kernel_rx_drops, open_bus
    from .contract import PLANT_ECUS, TCU_ECUS, Contract
    from .node import Node
    from .runners import RealtimeOptions, Terminated, apply_realtime_options, install_sigterm, run_realtime
    from .stats import write_stats
    from .sync import SyncMaster, SyncOptions, SyncParticipant

    if args.speed <= 0:
        raise BusError("--speed must be positive")
    install_sigterm()
    contract = Contract.load(args.dbc)
    opts = RealtimeOptions(
        speed=args.speed,
        spin_us=args.spin_us,
        fifo_priority=args.fifo,
        mlockall=args.mlockall,
        timer_slack_ns=args.timer_slack_ns,
        max_lag_ms=args.max_lag_ms,
        cpus=args.cpus,
    )
    for note in apply_realtime_options(opts):
        print(f"hil {role}: note: {note}", file=sys.stderr)
    if role == "plant":  # (imported per role: the TCU process needs neither numpy nor the plant)
        from plant.model import Plant
        from plant.scenario import load_scenario

        from .session import RunEnd

        sc = load_scenario(args.scenario)
        from plant.params import load_params

        model = Plant(load_params(args.params, tuple(args.set)), sc)
        ecus, sid = PLANT_ECUS, sc.scenario_id
        end = RunEnd(sc, args.dt_us)
    else:
        from tcu_stub.tcu import Tcu

        model, ecus, sid, end = Tcu(h=args.dt_us / 1e6), TCU_ECUS, 0, None
    n_steps = int(args.duration * 1e6 / args.dt_us) if args.duration else None
    bus = open_bus(getattr(args, "interface", None), getattr(args, "channel", None))
    mode = "synchronised time" if args.sync else f"speed {args.speed}"
    print(f"hil {role}: on {bus.channel_info}, step {args.dt_us} us, {mode}", file=sys.stderr)
    code = 0
    with bus:
        node = Node(role, contract, ecus, model, bus, args.dt_us, scenario_id=sid)
        stop = (lambda k: end.done(k, node.outputs)) if end else None
        try:
            if not args.sync:
                run_realtime(node, n_steps, args.dt_us, opts, on_step=stop)
            elif role == "plant":
                sopts = SyncOptions(
                    args.sync_timeout, args.sync_join_timeout, peers=args.sync_peers, spin_s=args.sync_spin_ms / 1e3
                )
                master = SyncMaster(node, bus, args.dt_us, sopts, opts)
                master.await_peers()
                master.run(n_steps, on_step=stop)
            else:
                sopts = SyncOptions(
                    args.sync_timeout, args.sync_join_timeout, participant=args.sync_id, spin_s=args.sync_spin_ms / 1e3
                )
                SyncParticipant(node, bus, args.dt_us, sopts, opts).run(n_steps)
        except (KeyboardInterrupt, Terminated):
            code = 0
        finally:
            drops = kernel_rx_drops(bus)
            if drops:
                print(f"hil {role}: the kernel dropped {drops} received frames (receive buffer full)", file=sys.stderr)
            if args.stats_json:
                write_stats(Path(args.stats_json), role, node, args.dt_us, drops)
    return code


def cmd_run(args: argparse.Namespace) -> int:
    from .buses import resolve
    from .runners import install_sigterm
    from .session import run_in_virtual_time, run_on_bus

    install_sigterm()  # SIGTERM unwinds like Ctrl-C: the trace is flushed and the report written

    iface, chan = resolve(args.bus)
    out = Path(args.out)
    if iface == "virtual":
        print(
            f"hil run: bus virtual (in-process, simulated time){' [auto: no vcan0]' if args.bus == 'auto' else ''}",
            file=sys.stderr,
        )
        rep = run_in_virtual_time(
            args.scenario,
            out,
            args.params,
            progress=True,
            dbc=args.dbc,
            plots=not args.no_plots,
            duration=args.duration,
            sync=args.sync,
            sets=tuple(args.set),
        )
    else:
        mode = "synchronised time" if args.sync else f"speed {args.speed}"
        print(f"hil run: bus {iface}:{chan}, two processes, {mode}", file=sys.stderr)
        rep = run_on_bus(
            args.scenario,
            out,
            iface,
            chan,
            args.speed,
            args.params,
            args.dbc,
            not args.no_plots,
            duration=args.duration,
            rt_args=shlex.split(args.rt_args),
            sync=args.sync,
            sets=tuple(args.set),
        )
    _summary(rep, out)
    if rep.get("interrupted"):
        return {"KeyboardInterrupt": 130}.get(rep["interrupted"], 143)
    return 0 if rep["acceptance"]["passed"] else 1


def _s(v: float | None) -> str:
    return "-" if v is None else f"{v:.3f} s"


def _summary(rep: dict, out: Path) -> None:
    print(
        f"scenario {rep['scenario']} on {rep['bus']}: {rep['duration_s']} s simulated, rtf {rep['rtf']}, "
        f"{rep['frames']} frames, e2e errors {rep['e2e_errors']}, timeouts {rep['timeouts']}, "
        f"overruns {rep['overruns']}"
    )
    for s in rep.get("shifts", []):
        print(
            f"  {s['from_gear']}->{s['to_gear']} at {s['t_request_s']:7.3f} s: "
            + (
                f"duration {s['duration_s']:.3f} s, prefill {_s(s['prefill_s'])}, torque {_s(s['torque_phase_s'])}, "
                f"inertia {_s(s['inertia_phase_s'])}, min torque ratio {s.get('min_output_torque_ratio')}, "
                f"peak jerk {s.get('peak_jerk_mps3')} m/s^3"
                if s["completed"]
                else f"NOT COMPLETED ({s.get('failure')})"
            )
        )
    if "final_gear" in rep:
        print(f"  final gear {rep['final_gear']}")
    if "cycle" in rep and "within_2kmh_fraction" in rep["cycle"]:
        c = rep["cycle"]
        print(
            f"  cycle {c['name']}: {c['within_2kmh_fraction']:.1%} of samples within +-2 km/h, "
            f"max error {c['max_error_kmh']} km/h, {c['distance_km']} km of {c['cycle_distance_km']} km"
        )
    acc = rep.get("acceptance", {"passed": True, "failures": []})
    print("acceptance: passed" if acc["passed"] else "acceptance: FAILED")
    for f in acc["failures"]:
        print(f"  - {f}")
    print(
        f"wrote {out / 'trace.log'}, {out / 'report.json'}"
        + (f", {len(rep.get('plots', []))} plots" if rep.get("plots") else "")
    )


def cmd_analyze(args: argparse.Namespace) -> int:
    from .analyze import analyze, print_summary

    res = analyze(
        args.trace,
        args.dbc,
        bitrate=args.bitrate,
        plots_dir=args.plots,
        signals=args.signal,
        export=args.export,
        speed=args.speed,
        scenario=args.scenario,
    )
    if args.json:
        print(json.dumps(res, indent=2))
    else:
        print_summary(res)
    return 0 if res["verdict"]["passed"] else 1


def cmd_vcan(args: argparse.Namespace) -> int:
    from .vcan import vcan_down, vcan_exec, vcan_up

    if args.action == "up":
        return vcan_up(args.channel)
    if args.action == "down":
        return vcan_down(args.channel)
    return vcan_exec(args.cmd, args.rwdir)


def cmd_bench(args: argparse.Namespace) -> int:
    if args.what == "analyze":
        from .bench_analyze import run

        res = run(args.frames, Path(args.out))
    elif args.what == "realtime":
        from .bench_realtime import run as run_rt

        res = run_rt(args.seconds, spin_us=args.spin_us, with_tcu=not args.plant_only)
    else:
        from .bench import run_bench

        res = run_bench(args.duration, Path(args.out))
    print(json.dumps(res, indent=2))
    return 0


def cmd_tune(args: argparse.Namespace) -> int:
    from .tune import print_tune, tune

    print_tune(tune(args.capacity, args.params))
    return 0


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(
        prog="hil", description="CAN-bus HIL emulator for a hydromechanical dual-clutch transmission."
    )
    sub = ap.add_subparsers(dest="command")

    r = sub.add_parser("run", help="run a scenario (default: the paper's up-shift run) and write trace, report, plots")
    r.add_argument(
        "scenario", nargs="?", default="upshift", help=f"one of {', '.join(list_scenarios())} or a TOML path"
    )
    r.add_argument(
        "--bus", default="auto", help="auto (vcan0 if present, else virtual), virtual, or <interface>:<channel>"
    )
    r.add_argument("--out", default="out", help="output directory (default ./out)")
    r.add_argument("--params", default="detailed", help="plant parameter file: detailed, ideal or a path")
    r.add_argument("--set", action="append", default=[], metavar="SECTION.KEY=VALUE", help=SET_HELP)
    r.add_argument("--speed", type=float, default=1.0, help="real bus only: simulated seconds per wall second")
    r.add_argument(
        "--rt-args",
        default="",
        help="real bus only: extra options for both processes, e.g. '--fifo 10 --max-lag-ms 50'",
    )
    r.add_argument("--dbc", default=None)
    r.add_argument("--duration", type=float, default=None, help="cut the scenario to this many simulated seconds")
    r.add_argument("--no-plots", action="store_true")
    r.add_argument(
        "--sync",
        action="store_true",
        help="synchronised time: on a real bus, the TCU process steps in lockstep with the plant; on --bus "
        "virtual, the lockstep bus that such a run reproduces frame for frame",
    )
    r.set_defaults(func=cmd_run)

    p = sub.add_parser(
        "plant",
        help="run the plant (MECH, ECM, ESC, HIL nodes) on a bus in real time",
        description="Plant node. Parameter files (plant/params/*.toml, SI units, source per value): "
        "detailed (hydromechanical clutch) and ideal (first-order capacity). Scenarios "
        f"(plant/scenarios/*.toml): {', '.join(list_scenarios())}.",
    )
    p.add_argument("--scenario", default="idle", help="driver inputs (default idle: no pedals)")
    p.add_argument("--params", default="detailed", help="parameter file: detailed, ideal or a TOML path")
    p.add_argument("--set", action="append", default=[], metavar="SECTION.KEY=VALUE", help=SET_HELP)
    p.add_argument("--sync-peers", type=int, default=1, help="--sync: participants to wait for before step 0")
    _rt_args(p)
    p.set_defaults(func=lambda a: _node_main(a, "plant"))

    t = sub.add_parser("tcu", help="run the TCU stub on a bus in real time")
    t.add_argument("--sync-id", type=int, default=1, help="--sync: this participant's number on the bus")
    _rt_args(t)
    t.set_defaults(func=lambda a: _node_main(a, "tcu"))

    a = sub.add_parser("analyze", help="analyse a candump trace: timing, E2E, bus load, shift KPIs")
    a.add_argument("trace")
    a.add_argument("--dbc", default=None)
    a.add_argument("--bitrate", type=int, default=None)
    a.add_argument("--json", action="store_true", help="machine-readable output")
    a.add_argument("--plots", default=None, metavar="DIR", help="write figure 9/10 style PNGs here")
    a.add_argument("--signal", nargs="*", default=None, help="also plot these signals")
    a.add_argument(
        "--export", default=None, metavar="FILE.csv", help="export decoded signals: .csv, .parquet or .mf4 (MDF4)"
    )
    a.add_argument("--speed", type=float, default=1.0, help="speed factor the trace was recorded at (hil --speed)")
    a.add_argument(
        "--scenario",
        default=None,
        help="judge against this scenario's [acceptance] (default: the one the trace names; none: only the checks "
        "every run must pass); exit code 1 when the verdict fails",
    )
    a.set_defaults(func=cmd_analyze)

    b = sub.add_parser("bench", help="closed-loop speed in virtual time (simulated s per wall s) and codec ratios")
    b.add_argument(
        "what",
        nargs="?",
        choices=["loop", "analyze", "realtime"],
        default="loop",
        help="loop: closed-loop speed; analyze: 1M-frame trace vs python-can+cantools; realtime: lateness vs bare loop",
    )
    b.add_argument("--duration", type=float, default=20.0, help="loop: simulated seconds of the up-shift run")
    b.add_argument("--seconds", type=float, default=60.0, help="realtime: wall seconds per loop")
    b.add_argument("--spin-us", type=int, default=0, help="realtime: busy-wait before each deadline")
    b.add_argument(
        "--plant-only",
        action="store_true",
        help="realtime: the plant without a controller (idle, the cheapest step) instead of the up-shift closed loop",
    )
    b.add_argument("--frames", type=int, default=1_000_000, help="analyze: frames in the generated trace")
    b.add_argument("--out", default="out/bench")
    b.set_defaults(func=cmd_bench)

    tu = sub.add_parser("tune", help="linearise the clutch actuator, T-sigma outer-loop gains and stability margins")
    tu.add_argument("--capacity", type=float, default=150.0, help="operating point, target capacity in Nm")
    tu.add_argument("--params", default="detailed")
    tu.set_defaults(func=cmd_tune)

    v = sub.add_parser("vcan", help="create/remove vcan0, or run a command where a vcan0 exists (a VM if needed)")
    vsub = v.add_subparsers(dest="action", required=True)
    for action in ("up", "down"):
        va = vsub.add_parser(action, help=f"{action} vcan0 (needs root and kernel CAN)")
        va.add_argument("--channel", default="vcan0")
        va.set_defaults(func=cmd_vcan)
    ve = vsub.add_parser("exec", help="run CMD with a vcan0: here if the kernel has CAN, else in a virtme-ng VM")
    ve.add_argument("--rwdir", default=".", help="directory the VM may write (default .)")
    ve.add_argument("cmd", nargs=argparse.REMAINDER, help="the command, after --")
    ve.set_defaults(func=cmd_vcan)
    return ap


def main(argv: list[str] | None = None) -> int:
    ap = build_parser()
    args = ap.parse_args(argv)
    if not getattr(args, "command", None):
        args = ap.parse_args(["run", *(argv or [])])
    try:
        return args.func(args)
    except Exception as exc:
        errors = _user_errors()
        cls = next((c for c in errors if isinstance(exc, c)), None)
        if cls is None:
            raise
        hint = errors[cls]
        if "hint" in str(exc).lower() or "`hil vcan" in str(exc):
            hint = None  # the message carries its own
        print(f"hil: error: {exc}" + (f" (hint: {hint})" if hint else ""), file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130
    except Terminated:  # SIGTERM: no traceback for a signal
        return 143


if __name__ == "__main__":
    sys.exit(main())
