"""Declared model I/O against the DBC: a renamed signal or a misspelt output stops start-up with one line."""

from __future__ import annotations

import subprocess
import sys

import pytest

from hil.can.contract import TCU_ECUS, Contract, ContractError
from hil.can.virtual_bus import VirtualBus, VirtualCanHub
from hil.runtime.node import Node
from tcu_stub.tcu import Tcu

INPUTS = ("n_Engine",)  # this module's test model declares what it reads, as plant.model and tcu_stub.tcu do


class MisspeltTcu:
    """The stub with one output key misspelt (S_CCV1 -> S_CCV_1): once silently held at its initial value."""

    def __init__(self) -> None:
        self.inner = Tcu()

    def step(self, t, inputs, stale):
        out = dict(self.inner.step(t, inputs, stale))
        out["S_CCV_1"] = out.pop("S_CCV1")
        return out


def test_a_misspelt_output_fails_on_the_first_step(contract):
    with VirtualBus(VirtualCanHub()) as bus:
        node = Node("tcu", contract, TCU_ECUS, MisspeltTcu(), bus)
        with pytest.raises(ContractError, match=r"not in the DBC: S_CCV_1; sent but never produced: S_CCV1"):
            node.tick(0)


def test_the_models_outputs_are_exactly_what_the_dbc_says_they_send(contract):
    """The plant and the stub produce every signal of the frames their ECUs send, and nothing else (checked
    by the node on the first step: it would raise)."""
    from hil.can.contract import PLANT_ECUS
    from plant.model import Plant
    from plant.scenario import load_scenario

    hub = VirtualCanHub()
    with VirtualBus(hub) as a, VirtualBus(hub) as b:
        pn = Node("plant", contract, PLANT_ECUS, Plant("detailed", load_scenario("idle")), a)
        tn = Node("tcu", contract, TCU_ECUS, Tcu(), b)
        pn.tick(0)
        tn.tick(0)
    assert pn._outputs_checked and tn._outputs_checked


def test_a_renamed_dbc_signal_stops_start_up_with_one_line(tmp_path):
    text = Contract.load().path.read_text().replace("S_CCV1", "S_CCV1_renamed")
    dbc = tmp_path / "renamed.dbc"
    dbc.write_text(text)
    r = subprocess.run(
        [sys.executable, "-P", "-m", "hil.cli", "run", "idle", "--bus", "virtual", "--dbc", str(dbc)]
        + ["--out", str(tmp_path / "out"), "--no-plots"],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert r.returncode == 2
    lines = r.stderr.strip().splitlines()
    # the contract refuses it first (dbc/names.py names the signal); the node's own check follows below
    assert "message TCU_ClutchCmd has no signal S_CCV1 (dbc/names.py names it)" in lines[-1]
    assert lines[-1].startswith("hil: error: ") and "Traceback" not in r.stderr


def test_a_model_reading_a_signal_no_received_message_carries_is_refused(contract):
    """The node's check of a model's declared inputs against what its node receives (a DBC may pass the names
    check and still route a signal elsewhere): here the plant is given the TCU's side of the bus."""
    from plant.model import Plant
    from plant.scenario import load_scenario

    hub = VirtualCanHub()
    with VirtualBus(hub) as a, pytest.raises(ContractError, match=r"plant: the model reads .*S_CCV1"):
        Node("plant", contract, TCU_ECUS, Plant("detailed", load_scenario("idle")), a)
