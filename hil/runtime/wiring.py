"""The one place where a model becomes a node: which ECUs it plays, its step, its scenario id.

Used by the virtual-time session, the node processes of `hil plant`/`hil tcu` and the benchmarks. The
plant and the TCU are imported only by the function that builds them: the TCU process needs neither numpy
nor the plant (seconds of start-up in the emulated VM).
"""

from __future__ import annotations

from pathlib import Path

import can

from hil.can.contract import PLANT_ECUS, TCU_ECUS, Contract
from hil.runtime.node import Model, Node


def plant_node(contract: Contract, bus: can.BusABC, plant: Model, dt_us: int = 1000, scenario_id: int = 0) -> Node:
    """The plant on `bus` as the MECH, ECM, ESC and HIL nodes."""
    return Node("plant", contract, PLANT_ECUS, plant, bus, dt_us, scenario_id=scenario_id)


def tcu_node(
    contract: Contract,
    bus: can.BusABC,
    dt_us: int = 1000,
    firmware: Model | None = None,
    adapt_path: Path | None = None,
) -> Node:
    """The TCU on `bus`: the stub (learning into `adapt_path`, if given), or other firmware that a test brings."""
    if firmware is None:
        from tcu_stub.tcu import Tcu

        firmware = Tcu(h=dt_us / 1e6, adapt_path=adapt_path)
    return Node("tcu", contract, TCU_ECUS, firmware, bus, dt_us)


def save_adaptation(node: Node) -> None:
    """The TCU stub stores what it learnt at the end of a run (other firmware: nothing to do)."""
    save = getattr(node.model, "save_adaptation", None)
    if save is not None:
        save()


def build_plant(scenario: str, params: str = "detailed", sets: tuple[str, ...] = ()):
    """(Plant, Scenario) from names or paths, checked (ScenarioError, ParameterError: one line each)."""
    from plant.model import Plant
    from plant.params import load_params
    from plant.scenario import load_scenario

    sc = load_scenario(scenario)
    return Plant(load_params(params, sets), sc), sc
