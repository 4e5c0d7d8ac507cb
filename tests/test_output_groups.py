"""The plant writes its outputs in groups, only those its node needs for the frames due: what it writes must be what
the plant that writes every output each step has, to the bit (the full step is the reference)."""

from __future__ import annotations

import math

import pytest

from dbc.names import Msg, Sig
from hil.analysis.shifts import DRIVING_GEAR_OUTPUTS
from hil.can.codec import Codec
from hil.runtime.node import _refresh_schedule
from hil.runtime.session import RunEnd
from hil.tools.bench import _Recording, plant_inputs_of_closed_loop, upshift_closed_loop
from plant.faults import parse_fault
from plant.model import ALL_GROUPS, EVERY_STEP, OUTPUT_GROUP_OF, OUTPUT_GROUPS, Plant
from plant.scenario import load_scenario


def _same(a: float, b: float) -> bool:
    return a == b or (math.isnan(a) and math.isnan(b))


def test_the_groups_cover_every_output_once_in_the_order_of_the_table():
    names = [name for group in OUTPUT_GROUPS for name in group]
    assert len(names) == len(set(names)) == len(OUTPUT_GROUP_OF)
    assert list(Plant("detailed", "idle").outputs) == names  # every output from the start, in that order


def test_the_schedule_asks_for_the_groups_of_every_frame_due_until_the_next_step(contract):
    codec = Codec(contract)
    clutch, speeds, health = (contract.messages[m] for m in (Msg.MECH_Clutch, Msg.MECH_Speeds, Msg.HIL_Health))
    c, s = (clutch, codec.tx_slot(Msg.MECH_Clutch)), (speeds, codec.tx_slot(Msg.MECH_Speeds))
    due = [[c], [s], [(health, None)], [c, s]]  # HIL_Health (slot None): the node's own values, no model output
    group_of = {Sig.p_Cyl1: 1, Sig.s_C2: 1, Sig.n_Output: 2, Sig.ScenarioId: 4}
    assert _refresh_schedule(due, group_of, 1) == [1, 2, 0, 3]
    assert _refresh_schedule(due, group_of, 2) == [3, 2, 3, 3]  # a step at k serves the sends at k and k + 1


@pytest.mark.parametrize(
    "faults",
    [
        (),
        ("speed_dropout:1@2-6", "position_stuck:2@3", "pressure_noise:1@1=0.3", "pressure_drift:2@4=0.5"),
    ],
    ids=["nominal", "sensor_faults"],
)
def test_a_plant_asked_for_the_groups_due_writes_what_the_full_step_has(faults):
    """Two plants stepped on the same inputs (the up-shift's closed loop, 8 s): one writes every output each step,
    the other the groups its node's schedule asks for. Every value written is the same, bit for bit, and at the end
    both have the same state (every output written from it)."""
    steps, _ = plant_inputs_of_closed_loop(8.0)
    fs = tuple(parse_fault(f) for f in faults)
    full, grouped = Plant("detailed", "upshift", fs), Plant("detailed", "upshift", fs)
    asked = 0
    for k, (inputs, stale, groups) in enumerate(steps):
        t = k * 1000 / 1e6
        want = full.step(t, inputs, stale)
        got = grouped.step(t, inputs, stale, groups)
        for bit, names in enumerate(OUTPUT_GROUPS):
            if (groups | EVERY_STEP) & (1 << bit):
                asked += len(names)
                bad = [n for n in names if not _same(got[n], want[n])]
                assert not bad, f"step {k}: {bad}"
    assert asked < 0.3 * len(steps) * len(OUTPUT_GROUP_OF)  # far fewer written than every output each step
    assert all(_same(a, b) for a, b in zip(grouped.write_outputs().values(), full.write_outputs(ALL_GROUPS).values()))
    assert grouped.nonfinite == full.nonfinite == 0


def test_a_run_that_ends_in_a_gear_has_the_driving_gear_written_at_every_step():
    """stop_in_gear is checked each step from the plant's outputs: RunEnd.watch has the node ask for those at every
    step (else they would be up to a frame cycle old, and the run could end a step later)."""
    need = 0
    for name in DRIVING_GEAR_OUTPUTS:
        need |= OUTPUT_GROUP_OF[name]
    sc = load_scenario("upshift")
    assert sc.stop_in_gear is not None
    for watched in (False, True):
        with upshift_closed_loop() as (hub, plant, tcu):
            if watched:
                RunEnd(sc, 1000).watch(plant)
            rec = _Recording(plant.model)
            plant.model = rec
            for k in range(200):
                hub.advance(k * 1_000_000)
                plant.tick(k)
                tcu.tick(k)
        every = all(groups & need == need for _, _, groups in rec.steps)
        assert every is watched
