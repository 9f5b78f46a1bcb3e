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


def where_text(where: dict) -> str:
    """A gap Diagnosis' `where` entry's range: '20.5-21.5 Hz', or its own text."""
    r = where["range"]
    return r if isinstance(r, str) else f"{r[0]:.4g}-{r[1]:.4g} {where['unit']}"


def gap_status(diag, received: dict[str, int], worker_nice: int | None) -> tuple[str, str, dict]:
    """gap_node's status of a core.gap Diagnosis: (level, message, key/values). OK when the
    model is adequate, WARN for any other verdict; numbers as text with their precision."""
    level = "OK" if diag.verdict == "adequate" else "WARN"
    message = (f"{diag.verdict}: effects {'+'.join(diag.effects) or 'none'}, gap "
               f"{diag.gap_before:.3g} -> {diag.gap_after:.3g} (floor {diag.gap_floor:.3g})")
    values = {
        "verdict": diag.verdict,
        "effect": diag.effect,
        "effects": ",".join(diag.effects),
        "alternatives": ";".join(",".join(c.names) for c in diag.alternatives),
        "gap_before": f"{diag.gap_before:.6g}",
        "gap_after": f"{diag.gap_after:.6g}",
        "gap_floor": f"{diag.gap_floor:.6g}",
        "unexplained_share": f"{diag.unexplained_share:.4g}",
        "gap_diff_before": f"{diag.gap_diff_base:.6g}",
        "gap_diff_after": f"{diag.chosen.gap_diff:.6g}",
        "gap_diff_floor": f"{diag.floor.diff_floor:.6g}",
        "window_s": f"{diag.split.n_samples / diag.split.fs_hz:.3g}",
    }
    for c in [*diag.ranking, *diag.combinations]:
        values[f"gap[{c.name}]"] = f"{c.gap:.6g}"
    for term in diag.discovered:
        values[f"discovered {term['expression']}"] = f"{term['gap']:.6g}"
    for w in diag.where:
        values[f"where {w['kind']} {where_text(w)}"] = f"{100 * w['share']:.1f} %"
    for sensor, n in received.items():
        values[f"received[{sensor}]"] = str(n)
    values["worker_nice"] = str(worker_nice)
    return level, message, values
