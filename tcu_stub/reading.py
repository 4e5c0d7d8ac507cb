"""What the TCU stub reads from the bus: the names of its inputs (checked at start-up against the DBC), and one
step's inputs in the units its calibration uses."""

from __future__ import annotations

from typing import Final

from .rails import X_GA

#: Messages whose loss is a fault: without them the clutches cannot be controlled.
CRITICAL_RX: Final[tuple[str, ...]] = ("MECH_Clutch", "MECH_Speeds", "ECM_Engine")
#: Every signal the TCU reads (checked at start-up against what the DBC says the TCU receives)
INPUTS = (
    *X_GA,
    "p_Supply",
    "p_Red1",
    "p_Red2",
    "AccelPedal",
    "BrakePedal",
    "EngineRunning",
    "T_Engine",
    "T_EngineDemand",
    "T_Oil",
    "n_Engine",
    "n_Output",
    "n_Shaft1",
    "n_Shaft2",
    "p_Cyl1",
    "p_Cyl2",
    "s_C1",
    "s_C2",
    "v_Vehicle",
)
# per half (0: K1, 1: K2). Final, and of any length: compiled code holds each as one tuple object it indexes (a
# fixed-length tuple is a C struct, built as a new Python tuple each time it is indexed by a variable)
P_CYL: Final[tuple[str, ...]] = ("p_Cyl1", "p_Cyl2")
S_C: Final[tuple[str, ...]] = ("s_C1", "s_C2")
P_RED: Final[tuple[str, ...]] = ("p_Red1", "p_Red2")


class Reading:
    """One step's inputs from the bus, in the units the calibration uses (read-only by convention: a plain class,
    which compiles to C fields; a frozen dataclass would set each field through object.__setattr__)."""

    __slots__ = (
        "n_engine_rpm",
        "n_output_rpm",
        "n_shaft_rpm",
        "t_engine_nm",
        "t_demand_nm",
        "pedal",
        "brake",
        "v_kmh",
        "engine_running",
    )

    def __init__(self, inp: dict[str, float]) -> None:
        t_engine = inp.get("T_Engine", 0.0)
        self.n_engine_rpm: float = inp.get("n_Engine", 0.0)
        self.n_output_rpm: float = inp.get("n_Output", 0.0)
        # a list: indexed by the half (a fixed-length tuple indexed by a variable is boxed in compiled code)
        self.n_shaft_rpm: list[float] = [inp.get("n_Shaft1", 0.0), inp.get("n_Shaft2", 0.0)]
        self.t_engine_nm: float = t_engine
        self.t_demand_nm: float = inp.get("T_EngineDemand", t_engine)  # the driver's demand before interventions
        self.pedal: float = inp.get("AccelPedal", 0.0) / 100.0  # 0..1
        self.brake: float = inp.get("BrakePedal", 0.0) / 100.0  # 0..1
        self.v_kmh: float = inp.get("v_Vehicle", 0.0)
        self.engine_running: bool = inp.get("EngineRunning", 0.0) >= 0.5
