"""Simulator of the thesis' test: road -> bus body -> portal -> door leaves -> accelerometers.

Physics in one place per concern: road (ISO 8608), body (bounce mode), door (the force law with
its named unmodelled effects, exact and RK4 integrators); the sensors (noise, quantisation,
delay, saturation) are core.sensor_chain, shared with the gap's measurement effects.
"""

from busdoor_ros.core.sim.door import (
    EFFECT_NAMES,
    EFFECT_PARAMS,
    EFFECT_RANGES,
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
    "EFFECT_NAMES",
    "EFFECT_PARAMS",
    "EFFECT_RANGES",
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
