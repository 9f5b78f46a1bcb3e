"""Simulator of the thesis' test: road -> bus body -> portal -> door leaves -> accelerometers.

Physics in one place per concern: road (ISO 8608), body (bounce mode), door (the force law with
its named unmodelled effects, exact and RK4 integrators); the sensors (noise, quantisation,
delay, saturation) are core.sensor_chain, shared with the gap's measurement effects. The
effects' vocabulary, parameters and ranges are the registry's (core.effects: EFFECT_NAMES,
REGISTRY[name].params / .ranges).
"""

from busdoor_ros.core.sim.door import (
    LEAVES,
    DoorResponse,
    Effect,
    ForceLaw,
    LeafParams,
    respond,
)
from busdoor_ros.core.sim.scenario import (
    Scenario,
    SimResult,
    Truth,
    default_leaves,
    read_floor_csv,
    resample_base,
    simulate,
)

__all__ = [
    "LEAVES",
    "DoorResponse",
    "Effect",
    "ForceLaw",
    "LeafParams",
    "Scenario",
    "SimResult",
    "Truth",
    "default_leaves",
    "read_floor_csv",
    "resample_base",
    "respond",
    "simulate",
]
