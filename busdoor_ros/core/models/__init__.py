"""Linear M-C-K models of the door (SDOF, 2DOF, 2D, 2D-2DOF): modes, closed forms, simulation."""

from busdoor_ros.core.models.builders import MODEL_KINDS, build, retune
from busdoor_ros.core.models.closed_forms import Forcing, modal_response, sdof_response
from busdoor_ros.core.models.discrete import Stream, discretize, simulate
from busdoor_ros.core.models.linear import LinearModel, modal_properties

__all__ = [
    "MODEL_KINDS",
    "Forcing",
    "LinearModel",
    "Stream",
    "build",
    "discretize",
    "modal_properties",
    "modal_response",
    "retune",
    "sdof_response",
    "simulate",
]
