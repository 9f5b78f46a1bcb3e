"""model_node: the thesis' door model, simulated live beside the measurements.

Forced mode (base_topic ''): a timer at fs_hz drives the model with the force F cos(omega t)
(or F, or nothing: `forcing`). Base mode (base_topic set, e.g. /busdoor/portal/imu): each
portal sample's y acceleration drives the model, and the answer carries the input's stamp.
Either way the predicted absolute door acceleration goes out as sensor_msgs/Imu on
/busdoor/model/<output_sensor>/imu (y = the model's output coordinate, x = z = 0), and the
modal properties on /busdoor/model/<output_sensor>/info (busdoor_interfaces/ModelInfo,
transient_local; the JSON on /busdoor/model/modal, std_msgs/String, is deprecated and kept for
one release). With follow_analyzer, the model's dominant mode tracks the analyzer's f0 and zeta
(/busdoor/<analyzer_sensor>/estimate, busdoor_interfaces/ModalEstimate; NaN is ignored).
"""

from __future__ import annotations

import json
import math

import numpy as np
from busdoor_interfaces.msg import ModalEstimate, ModelInfo
from rcl_interfaces.msg import (
    SetParametersResult,
)
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from rclpy.serialization import serialize_message
from sensor_msgs.msg import Imu
from std_msgs.msg import String

from busdoor_ros.core import imu_cdr, thesis
from busdoor_ros.core.errors import ParameterError
from busdoor_ros.core.models import Stream, discretize, modal_properties, retune
from busdoor_ros.core.models.builders import (
    DEFAULTS,
    FORCE_COORD,
    MODEL_KINDS,
    build,
    build_matrix,
)
from busdoor_ros.core.models.closed_forms import FORCINGS, Forcing
from busdoor_ros.core.models.discrete import HOLDS
from busdoor_ros.core.recording import SENSORS
from busdoor_ros.nodes.common import (
    ANALYSIS_QOS,
    declare_parameters,
    frame_id,
    imu_stamp_accel,
    make_imu,
    model_imu_topic,
    quiet_on_shutdown,
    run,
    topic,
    with_namespace,
)
from busdoor_ros.nodes.diagnostics import Diagnostics
from busdoor_ros.nodes.estimates import model_info

MODAL_TOPIC = topic("model", "modal")  # relative: /busdoor/model/modal by default
LATCHED_QOS = QoSProfile(
    depth=1, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL
)
KINDS = (*MODEL_KINDS, "matrix")
MATRIX_PARAMS = ("mass_matrix", "damping_matrix", "stiffness_matrix", "base_influence")
# The model of a `matrix` node when none is given: the thesis SDOF.
_MATRIX_DEFAULT = {
    "mass_matrix": [thesis.LEAF_MASS_KG],
    "damping_matrix": [thesis.LEAF_DAMPING_NS_PER_M],
    "stiffness_matrix": [thesis.LEAF_STIFFNESS_N_PER_M],
    "base_influence": [1.0],
}


def _physics_parameters(kind: str) -> dict:
    """m, k, c of a built-in kind, or the matrices of 'matrix' (nodes.common's table)."""
    if kind == "matrix":
        text = "row-major n x n (base_influence: n entries, 1 where the base drives the coordinate)"
        return {name: (default, f"{name}: {text}", False, None)
                for name, default in _MATRIX_DEFAULT.items()}
    units = {"m": "kg", "k": "N/m", "c": "N s/m"}
    return {name: (default, f"{name} in {units[name[0]]}", False, None)
            for name, default in DEFAULTS[kind].items()}


def _parameters(kind: str, coords: tuple[str, ...]) -> dict:
    """nodes.common's table of every parameter but the model and its physics (declared first,
    by kind); no ranges on the physics: the callback's reason says more, and catches NaN."""
    return {
        "output_coordinate": (FORCE_COORD.get(kind, "1"), "coordinate published as the door's "
                              f"y acceleration, one of {coords}", False, None),
        "output_sensor": ("left", f"publish on model/<output_sensor>/imu, one of {SENSORS}",
                          True, None),
        "base_topic": ("", "Imu topic whose y acceleration (m/s^2) excites the base (relative: "
                       "this namespace's); '' = forced mode driven by a timer", True, None),
        "forcing": ("periodic", f"forced mode: one of {FORCINGS}, F cos(omega t) for periodic",
                    False, None),
        "F": (25.0, "force amplitude in N", False, None),
        "omega": (10.730746216426404, "force frequency, rad/s", False, None),
        "fs_hz": (256.0, "sample rate in Hz: timer rate (forced) or the input's rate (base)",
                  True, (1.0, 1e6)),
        "hold": ("foh", f"input between samples: {HOLDS} (first-order = linear)", False, None),
        "follow_analyzer": (False, "digital twin: retune the dominant mode to the analyzer's "
                            "f0, zeta", False, None),
        "analyzer_sensor": ("left", "whose <sensor>/estimate (analyzer_node) the twin follows",
                            True, None),
        "twin_tolerance": (0.002, "relative change of f0 or zeta below which the twin keeps "
                           "its model", False, None),
    }


class ModelNode(Node):
    def __init__(self, node_name: str = "model_node", **kwargs) -> None:
        super().__init__(node_name, **with_namespace(kwargs))
        self._stream: Stream | None = None
        self._model = None
        self._twin: tuple[float, float] | None = None  # (f0_hz, zeta) applied by the twin
        self._analyzer: dict[str, float] = {}
        self._k = 0  # samples processed
        self._t0_ns: int | None = None
        self._last_stamp_ns: int | None = None
        self.gaps = 0
        self.published = 0
        self.add_on_set_parameters_callback(self._validate)

        declare_parameters(self, {"model": (
            "sdof", f"model type, one of {KINDS} (restart to change)", True, None)})
        kind = self.get_parameter("model").value
        if kind not in KINDS:
            raise ParameterError(f"model_node: model {kind!r} is not one of {KINDS}")
        self.kind = kind
        declare_parameters(self, _physics_parameters(kind))
        declare_parameters(self, _parameters(kind, self._coords()))
        self.add_post_set_parameters_callback(self._applied)

        self.fs_hz = float(self.get_parameter("fs_hz").value)
        sensor = self.get_parameter("output_sensor").value
        if sensor not in SENSORS:
            raise ParameterError(f"model_node: output_sensor {sensor!r} not one of {SENSORS}")
        self.frame = frame_id(sensor)
        self.sensor = sensor
        # The prediction goes out as CDR bytes patched in place (stamp, y): per sample a few us
        # instead of building and serializing an Imu (rclpy's publish takes serialized bytes).
        self._cdr = bytearray(serialize_message(make_imu(0, (0.0, 0.0, 0.0), self.frame)))
        self._y_offset = imu_cdr.accel_offset(self._cdr) + 8  # linear_acceleration.y
        self.pub = self.create_publisher(Imu, model_imu_topic(sensor), ANALYSIS_QOS)
        self.modal_pub = self.create_publisher(String, MODAL_TOPIC, LATCHED_QOS)  # deprecated
        self.info_pub = self.create_publisher(
            ModelInfo, topic("model", sensor, "info"), LATCHED_QOS
        )
        self._rebuild(reset=True)
        # '<ns>/model_node: model' at 1 Hz wall clock: the model, what it took and published
        self.diagnostics = Diagnostics(self, update=self._update_diagnostics)

        base_topic = self.get_parameter("base_topic").value
        if base_topic:
            # raw=True: stamp and y read straight from the CDR bytes (analyzer_node's reader)
            self.create_subscription(Imu, base_topic, self._on_base, ANALYSIS_QOS, raw=True)
            self.get_logger().info(f"{kind} model base-excited by {base_topic} at {self.fs_hz} Hz")
        else:
            self.create_timer(1.0 / self.fs_hz, self._on_timer)
            self.get_logger().info(
                f"{kind} model forced ({self._forcing().kind}) at {self.fs_hz} Hz"
            )
        analyzer = self.get_parameter("analyzer_sensor").value
        # analyzer_node's typed estimate of that door (NaN when it has none)
        self.create_subscription(
            ModalEstimate, topic(analyzer, "estimate"), self._on_estimate, ANALYSIS_QOS
        )

    # ------------------------------------------------------------ parameters -> model

    def _coords(self) -> tuple[str, ...]:
        if self.kind == "matrix":
            n = math.isqrt(len(self.get_parameter("mass_matrix").value))
            return tuple(str(i + 1) for i in range(max(n, 1)))
        return build(self.kind).coords

    def _values(self, changes: dict | None = None) -> dict:
        """Current parameter values (defaults for the not yet declared) with `changes` on top."""
        values = {}
        names = (
            MATRIX_PARAMS
            if getattr(self, "kind", None) == "matrix"
            else DEFAULTS.get(getattr(self, "kind", "sdof"), {})
        )
        for name in (
            *names,
            "output_coordinate",
            "forcing",
            "F",
            "omega",
            "hold",
            "fs_hz",
            "twin_tolerance",
        ):
            if self.has_parameter(name):
                values[name] = self.get_parameter(name).value
        values.update(changes or {})
        return values

    def _build(self, values: dict):
        if self.kind == "matrix":
            v = {**_MATRIX_DEFAULT, **{k: values[k] for k in MATRIX_PARAMS if k in values}}
            model = build_matrix(
                v["mass_matrix"],
                v["damping_matrix"],
                v["stiffness_matrix"],
                np.asarray(v["base_influence"], dtype=float),
            )
        else:
            model = build(self.kind, {k: values[k] for k in DEFAULTS[self.kind] if k in values})
        coord = values.get("output_coordinate")
        if coord is not None and coord not in model.coords:
            raise ParameterError(f"output_coordinate {coord!r} is not one of {list(model.coords)}")
        Forcing(values.get("forcing", "periodic"), float(values.get("F", 0.0)),
                float(values.get("omega", 0.0)))  # the core's checks (ParameterError)
        if values.get("hold", "foh") not in HOLDS:
            raise ParameterError(f"hold {values['hold']!r} is not one of {HOLDS}")
        tol = values.get("twin_tolerance", 0.0)
        if not (math.isfinite(tol) and tol >= 0):
            raise ParameterError(f"twin_tolerance must be >= 0, got {tol}")
        return model

    def _validate(self, params: list[Parameter]) -> SetParametersResult:
        changes = {}
        for p in params:
            if p.name.endswith("_matrix") or p.name == "base_influence":
                changes[p.name] = list(p.value)
            elif p.type_ in (Parameter.Type.DOUBLE, Parameter.Type.INTEGER):
                changes[p.name] = float(p.value)
            else:
                changes[p.name] = p.value
            if p.name == "model" and p.value not in KINDS:
                return SetParametersResult(
                    successful=False, reason=f"model {p.value!r} is not one of {KINDS}"
                )
        if not hasattr(self, "kind"):
            return SetParametersResult(successful=True)  # `model` itself, checked above
        if self._stream is None and any(n in MATRIX_PARAMS for n in changes):
            # rclpy declares one parameter at a time: a matrix is checked against its mates
            # once all are declared (in __init__, which raises ParameterError with the reason)
            if all(np.all(np.isfinite(changes[n])) for n in changes if n in MATRIX_PARAMS):
                return SetParametersResult(successful=True)
            return SetParametersResult(successful=False, reason="matrix entries must be finite")
        try:
            self._build(self._values(changes))
        except ParameterError as exc:
            self.get_logger().warning(f"parameter change refused: {exc}")
            return SetParametersResult(successful=False, reason=str(exc))
        return SetParametersResult(successful=True)

    def _applied(self, params: list[Parameter]) -> None:
        if self._stream is None:
            return  # still declaring
        self.get_logger().info(
            "parameters applied: " + ", ".join(f"{p.name}={p.value}" for p in params)
        )
        self._rebuild(reset=False)

    def _forcing(self) -> Forcing:
        v = self._values()
        return Forcing(v["forcing"], float(v["F"]), float(v["omega"]))

    def _rebuild(self, reset: bool) -> None:
        model = self._build(self._values())
        if self._twin is not None and self.get_parameter("follow_analyzer").value:
            model = retune(model, *self._twin)
        self._install(model, reset)

    def _install(self, model, reset: bool) -> None:
        disc = discretize(model, 1.0 / self.fs_hz, self.get_parameter("hold").value)
        if reset or self._stream is None or self._stream.disc.Phi.shape != disc.Phi.shape:
            self._stream = Stream(disc)
        else:
            self._stream.reset_model(disc)  # keep the door's state: no jump in the prediction
        self._model = model
        self._out = model.n * 2 + model.index(self.get_parameter("output_coordinate").value)
        self._publish_modal()

    @quiet_on_shutdown
    def _publish_modal(self) -> None:
        info = {
            "model": self._model.kind,
            "params": self._model.params,
            "mode": "base" if self.get_parameter("base_topic").value else "forced",
            "twin": None if self._twin is None else {"f0_hz": self._twin[0], "zeta": self._twin[1]},
            **modal_properties(self._model).as_dict(),
        }
        self.modal_pub.publish(String(data=json.dumps(info)))
        stamp = self.get_clock().now().to_msg()
        self.info_pub.publish(model_info(
            stamp, self.sensor, self._model, modal_properties(self._model), info["mode"], self._twin
        ))

    def _update_diagnostics(self) -> None:
        level = "WARN" if self.gaps else "OK"
        message = f"{self.kind} model, {self._k} samples" + (
            f", {self.gaps} input gaps" if self.gaps else "")
        base = self.get_parameter("base_topic").value
        values = {"model": self.kind, "mode": "base" if base else "forced", "base_topic": base,
                  "published": self.published, "input_gaps": self.gaps,
                  "twin_f0_hz": self._twin[0] if self._twin else None,
                  "twin_zeta": self._twin[1] if self._twin else None}
        self.diagnostics.set("model", level, message, self.frame, values)

    # ------------------------------------------------------------ digital twin

    def _on_estimate(self, msg: ModalEstimate) -> None:
        if math.isfinite(msg.f0_hz) and math.isfinite(msg.zeta):
            self._on_analyzer("f0_hz", msg.f0_hz)
            self._on_analyzer("zeta", msg.zeta)

    def _on_analyzer(self, what: str, value: float) -> None:
        if not math.isfinite(value) or value <= 0 and what == "f0_hz":
            return
        self._analyzer[what] = value
        if not self.get_parameter("follow_analyzer").value or len(self._analyzer) < 2:
            return
        f0, zeta = self._analyzer["f0_hz"], self._analyzer["zeta"]
        tol = self.get_parameter("twin_tolerance").value
        if self._twin is not None and all(
            abs(new - old) <= tol * abs(old)
            for new, old in zip((f0, zeta), self._twin, strict=True)
        ):
            return
        try:
            model = retune(self._build(self._values()), f0, zeta)
        except ParameterError as exc:
            self.get_logger().warning(f"digital twin: analyzer values refused: {exc}")
            return
        before = self._twin
        self._twin = (f0, zeta)
        self._install(model, reset=False)
        was = (
            "thesis parameters" if before is None else f"f0={before[0]:.4f} Hz zeta={before[1]:.4f}"
        )
        self.get_logger().info(
            f"digital twin: switched to f0={f0:.4f} Hz zeta={zeta:.4f} (was {was})"
        )

    # ------------------------------------------------------------ samples

    def _on_base(self, msg: bytes | Imu) -> None:
        stamp_ns, _, base_y, _ = imu_stamp_accel(msg)
        if self._last_stamp_ns is not None and stamp_ns - self._last_stamp_ns > 1.5e9 / self.fs_hz:
            self.gaps += 1
            if self.gaps == 1 or self.gaps % 100 == 0:
                self.get_logger().warning(
                    f"input gap before stamp {stamp_ns} ns ({self.gaps} so far): the model "
                    "assumes a uniform rate of fs_hz"
                )
        self._last_stamp_ns = stamp_ns
        self._step(stamp_ns, 0.0, base_y)

    def _on_timer(self) -> None:
        if self._t0_ns is None:
            self._t0_ns = self.get_clock().now().nanoseconds
        t_s = self._k / self.fs_hz
        force = float(self._forcing().signal(np.array([t_s]))[0])
        self._step(self._t0_ns + round(t_s * 1e9), force, 0.0)

    @quiet_on_shutdown
    def _step(self, stamp_ns: int, force_n: float, base_ms2: float) -> None:
        y = self._stream.step(np.array((force_n, base_ms2)))
        self._k += 1
        imu_cdr.write_stamp(self._cdr, stamp_ns)
        imu_cdr.write_accel(self._cdr, self._y_offset, y[self._out])
        self.pub.publish(bytes(self._cdr))
        self.published += 1


def main(args=None) -> None:
    run(ModelNode, args)
