"""Sim-to-real gap: baseline fit, held-out gap metrics, localisation, candidate effects, benchmark.

No rclpy here; the CLI (busdoor gap) and the gap node share these functions.
"""

from busdoor_ros.core.gap.diagnose import Diagnosis, Settings, diagnose

__all__ = ["Diagnosis", "Settings", "diagnose"]
