"""Eigenfrequency, damping and excitation estimators with uncertainty (pure numpy/scipy).

- sdof: the base-excited leaf's transmissibility H(f; f0, zeta)
- fit: maximum-likelihood fits (reference-based EIV transmissibility, output-only Whittle)
- window: checks and one estimate per door sensor and window; the configuration
- analyzer: the streaming Analyzer used by the node and the CLI alike
- baselines: the thesis' app. A method and Welch + half-power, for comparison
"""

from busdoor_ros.core.modal.analyzer import (
    Analyzer,
    StreamCounters,
    WindowResult,
    analyze_recording,
    analyze_whole,
    summary_table,
)
from busdoor_ros.core.modal.fit import FitResult, fit_transmissibility, fit_whittle
from busdoor_ros.core.modal.sdof import transmissibility
from busdoor_ros.core.modal.window import (
    AnalyzerConfig,
    ChannelWindow,
    DoorEstimate,
    diagnostic_level,
    estimate_door,
)

__all__ = [
    "Analyzer",
    "AnalyzerConfig",
    "ChannelWindow",
    "DoorEstimate",
    "FitResult",
    "StreamCounters",
    "WindowResult",
    "analyze_recording",
    "analyze_whole",
    "summary_table",
    "diagnostic_level",
    "estimate_door",
    "fit_transmissibility",
    "fit_whittle",
    "transmissibility",
]
