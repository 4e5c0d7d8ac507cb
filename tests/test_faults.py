"""Issue 14: the plant's fault library, the three ways in, the safety valve, the TCU's diagnosis and limp home."""

from __future__ import annotations

import math

import can
import pytest

from dbc.values import FaultKind, TcuFault, TcuReaction
from hil.can.codec import Codec
from hil.can.virtual_bus import VirtualBus, VirtualCanHub
from hil.runtime.wiring import plant_node
from plant.faults import KINDS, FaultError, from_table, make_fault, parse_fault
from plant.model import Plant
from plant.scenario import ScenarioError, load_scenario

OPEN = {"S_CCV1": -1.0, "S_CCV2": -1.0}


def _run(plant: Plant, seconds: float, inputs: dict | None = None, t0: float = 0.0) -> dict:
    out: dict = {}
    for k in range(int(round(seconds * 1000))):
        out = plant.step(t0 + k * 1e-3, inputs or OPEN)
    return out


# -- parsing: --fault, [[fault]] ----------------------------------------------------------------------------
def test_fault_texts_parse_and_bad_ones_say_what_is_wrong():
    f = parse_fault("valve_stuck:1@5=0.5")
    assert (f.kind, f.target, f.at_s, f.value, f.until_s) == (FaultKind.VALVE_STUCK, 1, 5.0, 0.5, math.inf)
    w = parse_fault("pump_weak:0@2-10")
    assert (w.at_s, w.until_s, w.value) == (2.0, 10.0, KINDS[FaultKind.PUMP_WEAK].default)
    for text, words in (
        ("valve_stuk:1@5", "unknown fault kind"),
        ("valve_stuck:3@5", "target 3 does not exist"),
        ("valve_stuck:1@5-4", "not a time window"),
        ("valve_stuck:1", "expected KIND:TARGET@T"),
        ("valve_stuck:1@x", "expected KIND:TARGET@T"),
        ("valve_sticky:1@0-0.005=0", r"value 0 x out of range \[1, 1000\]"),  # was a ZeroDivisionError in the plant
        ("valve_stuck:1@5=2", r"out of range \[-1, 1\]"),
        ("pump_weak:0@5=1.5", "out of range"),
        ("accumulator_gas_loss:0@5=0", "out of range"),
        ("pressure_noise:1@5=-1", "out of range"),
    ):
        with pytest.raises(FaultError, match=words):
            parse_fault(text)
    assert str(parse_fault(str(w))) == str(w)  # the report's text reads back


def test_a_scenario_carries_a_fault_timeline(tmp_path):
    path = tmp_path / "f.toml"
    path.write_text(
        "duration_s = 5.0\n[driver]\naccelerator = [[0.0, 0.0]]\n"
        '[[fault]]\nkind = "pump_weak"\nat_s = 1.0\nvalue = 0.2\nuntil_s = 3.0\n'
        '[[fault]]\nkind = "speed_dropout"\ntarget = 3\nat_s = 2.0\n'
    )
    sc = load_scenario(path)
    assert [str(f) for f in sc.faults] == ["pump_weak:0@1-3=0.2", "speed_dropout:3@2=0"]
    path.write_text('duration_s = 5.0\n[driver]\naccelerator = [[0.0, 0.0]]\n[[fault]]\nkind = "pump_weak"\n')
    with pytest.raises(ScenarioError, match="needs kind and at_s"):
        load_scenario(path)
    with pytest.raises(FaultError, match="target 7"):
        from_table({"kind": "actuator_jam", "target": 7, "at_s": 1.0}, "x.toml")


# -- each fault's effect in the plant -----------------------------------------------------------------------
def test_a_stuck_valve_fills_its_clutch_against_a_drain_command_and_the_safety_valve_opens_it():
    plant = Plant("detailed", "idle", (make_fault(FaultKind.VALVE_STUCK, 1, 1.0, 0.5),))
    out = _run(plant, 1.0)
    assert out["p_Cyl1"] < 0.5 and plant.fault_mask == 0
    out = _run(plant, 1.0, t0=1.0)
    assert plant.clutches[0].valve.spool.x == 0.5 and plant.fault_mask == 1 << (FaultKind.VALVE_STUCK - 1)
    assert out["p_Cyl1"] > 14.0 and out["T_C1_Cap"] > 100.0  # at the reduced pressure: engaged, uncommanded
    out = _run(plant, 0.5, {**OPEN, "SafetyValve1": 1.0}, t0=2.0)
    # vented: below the touch pressure (2.3 bar: the disc spring pushes the plate off), open again
    assert out["p_Red1"] < 1.0 and out["p_Cyl1"] < 2.0 and out["T_C1_Cap"] == 0.0
    assert out["p_Red2"] > 15.0  # the other half keeps its pressure


def test_supply_faults_change_the_pump_and_the_accumulator_and_end_with_their_window():
    plant = Plant("detailed", "idle", (make_fault(FaultKind.PUMP_WEAK, 0, 1.0, 0.25, until_s=2.0),))
    q0 = plant.supply.q_pump
    _run(plant, 1.5)
    assert plant.supply.q_pump == pytest.approx(0.25 * q0)
    _run(plant, 1.0, t0=1.5)
    assert plant.supply.q_pump == q0 and plant.fault_mask == 0
    assert [e for _, e, _ in plant.fault_log] == ["on", "off"]
    dead = Plant("detailed", "idle", (make_fault(FaultKind.PUMP_FAILURE, 0, 0.0),))
    out = _run(dead, 2.0)
    assert out["p_Supply"] < 1.0 and out["p_Red1"] < 1.0  # no oil, no pressure anywhere
    gas = Plant("detailed", "idle", (make_fault(FaultKind.ACCUMULATOR_GAS_LOSS, 0, 0.0, 0.1),))
    gas.step(0.0, OPEN)
    assert gas.supply.v_gas == pytest.approx(0.1 * Plant("detailed", "idle").supply.v_gas)


def test_reducing_valve_faults_stuck_high_and_drifting():
    high = Plant("detailed", "idle", (make_fault(FaultKind.REDUCER_STUCK_HIGH, 2, 1.0),))
    out = _run(high, 3.0)
    assert out["p_Red2"] > 40.0 and out["p_Red2"] == pytest.approx(out["p_Supply"], abs=3.0)
    assert 15.0 < out["p_Red1"] < 17.5
    drift = Plant("detailed", "idle", (make_fault(FaultKind.REDUCER_DRIFT, 1, 1.0, -2.0),))
    out = _run(drift, 3.0)
    assert drift.reducers[0].p_set == pytest.approx(16e5 - 2.0 * 2e5 + 2e2, rel=1e-3)  # 2 s at -2 bar/s
    assert out["p_Red1"] == pytest.approx(12.0, abs=1.0)


def test_sensor_faults_change_only_what_the_sensor_reports():
    faults = (
        make_fault(FaultKind.PRESSURE_OFFSET, 1, 0.5, 3.0),
        make_fault(FaultKind.PRESSURE_OUT_OF_RANGE, 2, 0.5),
        make_fault(FaultKind.POSITION_LOST, 1, 0.5),
        make_fault(FaultKind.SPEED_DROPOUT, 3, 0.5),
    )
    plant, ref = Plant("detailed", "upshift", faults), Plant("detailed", "upshift")
    cmd = {"S_CCV1": 0.3, "S_CCV2": -1.0}
    a, b = _run(plant, 1.0, cmd), _run(ref, 1.0, cmd)
    assert a["p_Cyl1"] == pytest.approx(b["p_Cyl1"] + 3.0) and a["p_Cyl2"] == 40.95
    assert a["s_C1"] == 0.0 < b["s_C1"] and a["n_Output"] == 0.0
    assert a["T_C1_Cap"] == b["T_C1_Cap"]  # the truth is untouched
    stuck = Plant(
        "detailed", "idle", (make_fault(FaultKind.PRESSURE_STUCK, 1, 0.3), make_fault(FaultKind.POSITION_STUCK, 1, 0.3))
    )
    held = _run(stuck, 0.3, cmd)
    out = _run(stuck, 0.5, cmd, t0=0.3)
    assert out["p_Cyl1"] == held["p_Cyl1"] and out["s_C1"] == held["s_C1"]
    assert stuck.clutches[0].p / 1e5 > held["p_Cyl1"] + 3.0  # the real pressure went on rising


def test_judder_gives_a_negative_friction_gradient_on_one_clutch():
    plant = Plant("detailed", "idle", (make_fault(FaultKind.CLUTCH_JUDDER, 1, 0.0, -0.004),))
    plant.step(0.0, OPEN)
    dl = plant.driveline
    from plant.driveline import S1, S2, E

    dl.w[E], dl.w[S1], dl.w[S2] = 80.0, 80.0, 80.0  # no slip: the gradient's full effect
    plant._update_linings()
    assert plant.clutches[0].mu == pytest.approx(plant.clutches[1].mu + 0.004 * plant.friction.judder_band)
    dl.w[S1] = dl.w[S2] = 80.0 - 2 * plant.friction.judder_band  # slip past the band: no judder term
    plant._update_linings()
    assert plant.clutches[0].mu == pytest.approx(plant.clutches[1].mu)


def test_a_jammed_rail_does_not_move_and_a_failed_synchroniser_never_indexes():
    plant = Plant("detailed", "idle", (make_fault(FaultKind.ACTUATOR_JAM, 1, 0.0),))
    out = _run(plant, 1.0, {**OPEN, "S_GA1": -1.0, "S_GA3": -1.0})
    assert out["x_GA1"] == 0.0 and out["x_GA3"] < -8.0  # rail 1/3 jammed in neutral, 2/4 in 2nd
    sync = Plant("detailed", "launch", (make_fault(FaultKind.SYNC_FAILURE, 3, 0.0),))
    # the engine drags shaft 2 through the open clutch's drag: 2nd must be synchronised to the standing output
    out = _run(sync, 3.0, {**OPEN, "S_GA3": -1.0})
    assert sync.actuators.syncing(2)[1] == 0.0 and out["GearEngaged2"] == 0 and -4.5 < out["x_GA3"] < -3.5


# -- HIL_FaultCmd -------------------------------------------------------------------------------------------
def _command_node(contract, allowed: bool):
    hub = VirtualCanHub()
    plant = Plant("detailed", "idle")
    pb, tester = VirtualBus(hub), VirtualBus(hub)
    node = plant_node(contract, pb, plant, allow_fault_commands=allowed)
    return hub, plant, pb, tester, node


def _send(hub, tester, node, data: bytes, k: int) -> None:
    tester.send(can.Message(arbitration_id=0x3F8, data=data, is_extended_id=False))
    hub.advance((k + 1) * 1_000_000)
    node.tick(k + 1)


def test_fault_commands_are_refused_and_counted_without_the_option(contract):
    hub, plant, pb, tester, node = _command_node(contract, allowed=False)
    codec = Codec(contract)
    frame = codec.encode("HIL_FaultCmd", {"FaultAction": 1, "FaultKind": 1, "FaultTarget": 1, "FaultValue": 0.5})
    _send(hub, tester, node, frame, 0)
    assert plant.pending == [] and plant.active == []
    assert node.fault_commands.rejected == 1 and node.fault_commands.accepted == 0
    assert "--allow-fault-commands" in node.fault_commands.log[0][1]
    health = node.fault_commands.health()
    assert health["FaultCmdRejected"] == 1.0 and health["FaultsActive"] == 0.0
    pb.shutdown()
    tester.shutdown()


def test_fault_commands_with_the_option_set_clear_and_check_their_frames(contract):
    hub, plant, pb, tester, node = _command_node(contract, allowed=True)
    codec = Codec(contract)
    enc = lambda **v: codec.encode("HIL_FaultCmd", {"FaultTarget": 1, "FaultValue": 0.0, "FaultKind": 1, **v})  # noqa: E731
    _send(hub, tester, node, enc(FaultAction=1, FaultKind=int(FaultKind.VALVE_STUCK), FaultValue=0.4), 0)
    node.tick(2)
    assert [f.kind for f in plant.active] == [FaultKind.VALVE_STUCK] and plant.clutches[0].valve.spool.x == 0.4
    bad = bytearray(enc(FaultAction=1, FaultKind=int(FaultKind.PUMP_WEAK), FaultTarget=0))
    bad[5] ^= 0xFF  # a corrupted frame: its CRC fails
    _send(hub, tester, node, bytes(bad), 2)
    _send(hub, tester, node, enc(FaultAction=1, FaultKind=int(FaultKind.ACTUATOR_JAM), FaultTarget=9), 3)  # no rail 9
    assert node.fault_commands.rejected == 2
    _send(hub, tester, node, enc(FaultAction=1, FaultKind=int(FaultKind.VALVE_STICKY), FaultValue=0.0), 4)  # range
    assert node.fault_commands.rejected == 3 and "out of range" in node.fault_commands.log[-1][1]
    _send(hub, tester, node, enc(FaultAction=0, FaultKind=int(FaultKind.VALVE_STUCK)), 5)
    assert plant.active == [] and not plant.clutches[0].valve.spool.jammed
    assert node.fault_commands.accepted == 2
    pb.shutdown()
    tester.shutdown()


# -- the TCU's diagnosis and reaction, closed loop on the virtual bus ---------------------------------------
@pytest.mark.slow
def test_a_valve_stuck_open_on_the_idle_half_ends_in_limp_home_on_the_other_without_tie_up(tmp_path):
    from hil.analysis import safety
    from hil.analysis.analyze import read_in_sim_time
    from hil.can.contract import Contract
    from hil.runtime.run_spec import RunSpec
    from hil.runtime.session import run_in_virtual_time
    from hil.traces.reader import decode_trace

    rep = run_in_virtual_time(RunSpec("cruise5", tmp_path, plots=False, faults=("valve_stuck:2@20=0.5",)))
    assert rep["faults_injected"][0] == {"t_s": 20.0, "event": "on", "fault": "valve_stuck:2@20=0.5"}
    contract = Contract.load()
    dec = decode_trace(contract, read_in_sim_time(tmp_path / "trace.log", contract)[0])
    diag = safety.diagnosis(dec, 20.0)
    assert diag["tcu_fault"] == TcuFault.VALVE_K2.name and diag["reaction"] == TcuReaction.LIMP_ODD.name
    assert diag["detect_s"] < 0.5
    crit = safety.criteria(dec, 6500.0, "end", 20.0)
    assert all(c["ok"] for c in crit.values()), crit
    gd = dec["GearCmd"] if "GearCmd" in dec else dec["TCU_GearCmd"]
    assert gd["SafetyValve2"][-1] == 1.0 and gd["SafetyValve1"].max() == 0.0
    assert dec["HIL_Truth"]["GearEngaged1"][-1] in (5, 7) and dec["HIL_Truth"]["GearEngaged2"][-1] == 0


# -- faults on the bus --------------------------------------------------------------------------------------
def test_bus_fault_texts_parse_and_bad_ones_say_what_is_wrong(contract):
    from hil.can.bus_faults import BusFaultError, BusFaultInjector, parse_bus_fault

    f = parse_bus_fault("MECH_Clutch:delay@5-6=20")
    assert (f.message, f.action, f.at_s, f.until_s, f.value) == ("MECH_Clutch", "delay", 5.0, 6.0, "20")
    for text, words in (
        ("MECH_Clutch:drop@5", "expected MESSAGE:ACTION"),
        ("MECH_Clutch:smash@5-6", "unknown"),
        ("MECH_Clutch:delay@5-6", "needs a delay"),
        ("MECH_Clutch:freeze@5-6", "needs the signal"),
        ("MECH_Clutch:drop@6-5", "not a time window"),
    ):
        with pytest.raises(BusFaultError, match=words):
            parse_bus_fault(text)
    for text, words in (("NO_Such:drop@1-2", "no message"), ("MECH_Clutch:freeze@1-2=n_Output", "no signal")):
        with pytest.raises(BusFaultError, match=words):
            BusFaultInjector(contract, [parse_bus_fault(text)], {"MECH_Clutch"}, set())


def test_each_bus_fault_action_changes_frames_only_in_its_window(contract):
    from hil.can.bus_faults import BusFaultInjector, parse_bus_fault

    data = bytes([0x5A, 0x03, 1, 2, 3, 4, 5, 6])
    fid = contract.messages["MECH_Clutch"].frame_id
    results = {}
    for action, value in (
        ("drop", ""),
        ("delay", "20"),
        ("repeat", ""),
        ("corrupt_crc", ""),
        ("corrupt_counter", ""),
        ("wrong_dlc", ""),
    ):
        text = f"MECH_Clutch:{action}@1-2" + (f"={value}" if value else "")
        inj = BusFaultInjector(contract, [parse_bus_fault(text)], {"MECH_Clutch"}, set())
        assert inj.frame(fid, data, 0.5, "tx", "MECH_Clutch") == [(0.0, data)]  # before the window: untouched
        results[action] = inj.frame(fid, data, 1.5, "tx", "MECH_Clutch")
        assert inj.frame(fid, data, 2.0, "tx", "MECH_Clutch") == [(0.0, data)]  # the window has ended
        assert inj.changed == 1 and inj.log[0][3] == action
    assert results["drop"] == [] and results["delay"] == [(0.02, data)] and results["repeat"] == [(0.0, data)] * 2
    assert results["corrupt_crc"] == [(0.0, bytes([0xA5]) + data[1:])]
    assert results["corrupt_counter"][0][1][1] == 0x0B and results["wrong_dlc"] == [(0.0, data[:-1])]
    inj = BusFaultInjector(contract, [parse_bus_fault("MECH_Clutch:freeze@1-2=p_Cyl1")], {"MECH_Clutch"}, set())
    assert inj.freeze("MECH_Clutch", {"p_Cyl1": 3.0, "p_Cyl2": 1.0}, 1.0) == {"p_Cyl1": 3.0, "p_Cyl2": 1.0}
    assert inj.freeze("MECH_Clutch", {"p_Cyl1": 9.0, "p_Cyl2": 2.0}, 1.5) == {"p_Cyl1": 3.0, "p_Cyl2": 2.0}
    assert inj.freeze("MECH_Clutch", {"p_Cyl1": 9.0, "p_Cyl2": 2.0}, 2.5)["p_Cyl1"] == 9.0


@pytest.mark.slow
def test_bus_faults_in_a_run_show_what_was_sent_and_what_was_delivered(tmp_path):
    import csv

    from hil.can.contract import Contract
    from hil.runtime.run_spec import RunSpec
    from hil.runtime.session import run_in_virtual_time
    from hil.traces.reader import read_candump

    rep = run_in_virtual_time(
        RunSpec(
            "cruise5",
            tmp_path,
            plots=False,
            duration=21.0,
            bus_faults=("TCU_ClutchCmd:drop@20-20.5", "MECH_Clutch:drop@20.2-20.3"),
        )
    )
    rows = list(csv.DictReader(open(tmp_path / "bus_faults.csv")))
    rx = [r for r in rows if r["message"] == "TCU_ClutchCmd"]
    tx = [r for r in rows if r["message"] == "MECH_Clutch"]
    assert len(rx) == 250 and len(tx) == 50 and all(r["delivered"] == "" for r in rows)
    assert rep["bus_fault_frames"] == 300 and rep["timeouts"] >= 2  # the plant's and the TCU's timeouts
    contract = Contract.load()
    frames = read_candump(tmp_path / "trace.log").frames
    t_cmd = frames[contract.messages["TCU_ClutchCmd"].frame_id].t
    t_mech = frames[contract.messages["MECH_Clutch"].frame_id].t
    assert ((t_cmd > 20.0) & (t_cmd < 20.5)).sum() >= 245  # the TCU sent them: on the bus, not delivered
    assert ((t_mech > 20.2) & (t_mech < 20.3)).sum() == 0  # the plant's own: never on the bus


@pytest.mark.slow
def test_the_safety_criteria_catch_a_stuck_valve_when_the_tcu_does_not_react(tmp_path):
    """The judge must be able to fail: the same fault with the stub's diagnosis switched off ties the gearbox up."""
    from hil.analysis import safety
    from hil.analysis.analyze import read_in_sim_time
    from hil.can.contract import Contract
    from hil.runtime.run_spec import RunSpec
    from hil.runtime.session import run_in_virtual_time
    from hil.traces.reader import decode_trace
    from tcu_stub.tcu import Tcu, load_tcu_params

    prm = load_tcu_params()
    prm["diagnosis"]["enabled"] = False
    run_in_virtual_time(
        RunSpec("cruise5", tmp_path, plots=False, duration=24.0, faults=("valve_stuck:2@20=0.5",)),
        tcu_factory=lambda: Tcu(prm),
    )
    contract = Contract.load()
    dec = decode_trace(contract, read_in_sim_time(tmp_path / "trace.log", contract)[0])
    assert not safety.diagnosis(dec, 20.0)["detected"]
    crit = safety.criteria(dec, 6500.0, "end", 20.0)
    assert not crit["unintended_engagement"]["ok"] and not crit["no_tie_up"]["ok"], crit


@pytest.mark.slow
def test_a_small_fault_matrix_writes_its_table_csv_and_heat_map(tmp_path):
    from hil.tools.fault_matrix import run_matrix

    rows = run_matrix(
        tmp_path, ["none", "valve_stuck", "speed_dropout", "bus: MECH_Clutch drop 0.5 s"], ["cruise in 5th"], workers=1
    )
    by = {r["fault"]: r for r in rows}
    assert not by["none"]["detected"] and by["none"]["passed"]
    assert by["valve_stuck"]["tcu_fault"] == "VALVE_K2" and by["valve_stuck"]["reaction"] == "LIMP_ODD"
    assert by["speed_dropout"]["reaction"] == "SUBSTITUTE"
    assert by["bus: MECH_Clutch drop 0.5 s"]["tcu_fault"] == "RX_TIMEOUT"
    assert all(r["seen_in_trace"] for r in rows)
    table = (tmp_path / "matrix.md").read_text()
    assert table.count("\n| ") == 4 and "cells pass every safety criterion" in table
    assert len((tmp_path / "matrix.csv").read_text().splitlines()) == 5
    assert (tmp_path / "matrix.png").stat().st_size > 10000
