"""One diagnostics task per node, the way diagnostic_updater runs it.

Statuses are named `<namespace>/<node name>: <task>` (the namespace tells two buses apart on one
/diagnostics), published together on /diagnostics at 1 Hz of wall-clock (steady) time, stamped
with the node clock's now (sim time when use_sim_time is set; never a recording's 1970), and a
task's last status is republished until it changes, so diagnostic_aggregator (5 s) only marks
a node stale when the node is gone.
"""

from __future__ import annotations

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rclpy.clock import Clock, ClockType

from busdoor_ros.nodes.common import quiet_on_shutdown

LEVELS = {
    "OK": DiagnosticStatus.OK,
    "WARN": DiagnosticStatus.WARN,
    "ERROR": DiagnosticStatus.ERROR,
    "STALE": DiagnosticStatus.STALE,
}
PERIOD_S = 1.0
TOPIC = "/diagnostics"  # absolute: one topic for every namespace, as diagnostic_updater does


def text(value) -> str:
    """A KeyValue's value: floats in full (repr), sequences as [a, b], None as ''."""
    if isinstance(value, float):
        return repr(value)
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(text(v) for v in value) + "]"
    return "" if value is None else str(value)


class Diagnostics:
    """The diagnostics task of `node`: set() a status per task; the timer publishes them all."""

    def __init__(self, node, period_s: float = PERIOD_S, update=None) -> None:
        """update(): called before each publication, to refresh the statuses (counters)."""
        self.node = node
        self._update = update
        self.prefix = node.get_fully_qualified_name().lstrip("/")
        self.statuses: dict[str, DiagnosticStatus] = {}
        self.published = 0  # arrays sent
        self._pub = node.create_publisher(DiagnosticArray, TOPIC, 10)
        self._timer = node.create_timer(
            period_s, self.publish, clock=Clock(clock_type=ClockType.STEADY_TIME)
        )

    def name(self, task: str) -> str:
        return f"{self.prefix}: {task}"

    def set(self, task: str, level: str, message: str, hardware_id: str,
            values: dict | None = None) -> DiagnosticStatus:
        """The status of `task` from now on (level: OK | WARN | ERROR | STALE)."""
        status = DiagnosticStatus(
            level=LEVELS[level], name=self.name(task), message=message, hardware_id=hardware_id,
            values=[KeyValue(key=str(k), value=text(v)) for k, v in (values or {}).items()],
        )
        self.statuses[task] = status
        return status

    @property
    def context(self):
        return self.node.context

    @quiet_on_shutdown
    def publish(self) -> None:
        """Every task's last status in one array, stamped with the node clock's now."""
        if self._update is not None:
            self._update()
        if not self.statuses:
            return
        msg = DiagnosticArray(status=list(self.statuses.values()))
        msg.header.stamp = self.node.get_clock().now().to_msg()
        self._pub.publish(msg)
        self.published += 1
