"""model_node in a graph: base-excited by the replayed portal it predicts what the offline
simulation predicts (to 1e-9); forced by the thesis' F cos(omega t); parameters validated;
the digital twin follows the analyzer."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from busdoor_interfaces.msg import ModalEstimate, ModelInfo
from rclpy.exceptions import InvalidParameterValueException
from rclpy.node import Node
from rclpy.parameter import Parameter
from sensor_msgs.msg import Imu
from std_msgs.msg import String

from busdoor_ros.core.errors import ParameterError
from busdoor_ros.core.models import build, modal_properties, simulate
from busdoor_ros.core.models.closed_forms import Forcing
from busdoor_ros.core.recording import read_csv, stamps_ns
from busdoor_ros.nodes.common import (
    ANALYSIS_QOS,
    NAMESPACE,
    imu_topic,
    model_imu_topic,
    ns_from_time,
)
from busdoor_ros.nodes.model_node import LATCHED_QOS, MODAL_TOPIC, ModelNode
from busdoor_ros.nodes.replay_node import ReplayNode

STOP_S = 3.0  # 768 portal samples: enough for the door's transient, quick on 2 cores


class Listener(Node):
    def __init__(self, **kwargs) -> None:
        super().__init__("model_listener", start_parameter_services=False, namespace=NAMESPACE,
                         **kwargs)
        self.imu: list[Imu] = []
        self.modal: list[dict] = []
        self.info: list[ModelInfo] = []
        self.create_subscription(ModelInfo, "/busdoor/model/left/info", self.info.append,
                                 LATCHED_QOS)
        self.create_subscription(Imu, model_imu_topic("left"), self.imu.append, ANALYSIS_QOS)
        self.create_subscription(
            String, MODAL_TOPIC, lambda m: self.modal.append(json.loads(m.data)), LATCHED_QOS
        )

    def stamps(self) -> np.ndarray:
        return np.array([ns_from_time(m.header.stamp) for m in self.imu], dtype=np.int64)

    def accel(self) -> np.ndarray:
        return np.array(
            [
                (m.linear_acceleration.x, m.linear_acceleration.y, m.linear_acceleration.z)
                for m in self.imu
            ]
        ).reshape(-1, 3)


def model_node(ros_graph, **params) -> ModelNode:
    overrides = [Parameter(k, value=v) for k, v in params.items()]
    return ros_graph.add(ModelNode(context=ros_graph.context, parameter_overrides=overrides))


def test_base_excited_prediction_equals_offline_simulation(ros_graph, bundled_sample):
    listener = ros_graph.add(Listener(context=ros_graph.context))
    node = model_node(ros_graph, base_topic=imu_topic("portal"))
    replay = ros_graph.add(
        ReplayNode(
            context=ros_graph.context,
            parameter_overrides=[
                Parameter("recording", value=str(bundled_sample.csv)),
                Parameter("sensors", value=["portal"]),
                Parameter("stop_s", value=STOP_S),
                Parameter("rate_factor", value=0.0),
                Parameter("min_subscribers", value=1),
            ],
        )
    )
    rec = read_csv(bundled_sample.csv).select(None, STOP_S)
    n = rec.n_samples
    assert ros_graph.spin_until(lambda: replay.done and len(listener.imu) >= n, timeout_s=30.0), (
        f"{len(listener.imu)} of {n} predictions"
    )
    assert node.gaps == 0
    np.testing.assert_array_equal(listener.stamps(), stamps_ns(rec.time_s))  # stamped like input
    offline = simulate(build("sdof"), rec.time_s, base_ms2=rec.axis_ms2("portal", "y")).a[:, 0]
    got = listener.accel()
    assert np.all(got[:, [0, 2]] == 0.0)
    assert np.abs(got[:, 1] - offline).max() <= 1e-9 * np.abs(offline).max()
    assert all(m.header.frame_id == "busdoor_left" for m in listener.imu)


def test_forced_by_the_thesis_force_and_modal_topic(ros_graph):
    listener = ros_graph.add(Listener(context=ros_graph.context))
    model_node(ros_graph)
    assert ros_graph.spin_until(lambda: len(listener.imu) >= 64 and listener.modal, timeout_s=10.0)
    stamps = listener.stamps()
    t = (stamps - stamps[0]) / 1e9
    np.testing.assert_allclose(t, np.arange(t.size) / 256.0, atol=1e-9)  # exact sample times
    forcing = Forcing("periodic", 25.0, 10.730746216426404)
    offline = simulate(build("sdof"), t, forcing.signal(t)).a[:, 0]
    got = listener.accel()[:, 1]
    assert np.abs(got - offline).max() <= 1e-9 * np.abs(offline).max()
    modal = listener.modal[-1]
    props = modal_properties(build("sdof"))
    assert modal["f0_hz"][0] == pytest.approx(props.f0_hz[0], rel=1e-12)
    assert modal["zeta"][0] == pytest.approx(props.zeta[0], rel=1e-12)
    # the typed model info: the thesis SDOF, k = m (2 pi f0)^2, zeta = c / (2 sqrt(k m))
    assert ros_graph.spin_until(lambda: listener.info, timeout_s=5.0)
    info = listener.info[-1]
    params = dict(zip(info.param_names, info.param_values, strict=True))
    assert (info.model, info.mode, info.sensor, info.twin) == ("sdof", "forced", "left", False)
    assert params == {"m": 80.0, "k": pytest.approx(344531.52, rel=1e-8), "c": 670.0}
    assert info.f0_hz[0] == pytest.approx(math.sqrt(params["k"] / 80.0) / (2 * math.pi), rel=1e-12)
    assert info.zeta[0] == pytest.approx(670.0 / (2 * math.sqrt(params["k"] * 80.0)), rel=1e-12)
    assert info.classical_damping and math.isnan(info.twin_f0_hz)
    assert info.header.stamp.sec > 0  # the node clock, not 1970


def test_parameters_refused_with_reason_and_applied_live(ros_graph):
    listener = ros_graph.add(Listener(context=ros_graph.context))
    node = model_node(ros_graph, base_topic=imu_topic("portal"))
    for name, value, reason in (
        ("m", 0.0, "m (mass) must be > 0"),
        ("k", -1.0, "k (stiffness) must be > 0"),
        ("c", -5.0, "c (damping) must be >= 0"),
        ("c", float("nan"), "c must be finite"),
        ("output_coordinate", "y", "not one of"),
        ("hold", "cubic", "hold"),
        ("twin_tolerance", -0.1, "twin_tolerance must be >= 0"),
        ("omega", -1.0, "omega must be >= 0"),
    ):
        result = node.set_parameters([Parameter(name, value=value)])[0]
        assert not result.successful and reason in result.reason, (name, result.reason)
    assert node.get_parameter("m").value == 80.0
    result = node.set_parameters([Parameter("k", value=4 * 344531.52293809)])[0]
    assert result.successful
    assert ros_graph.spin_until(
        lambda: listener.modal and listener.modal[-1]["params"]["k"] == 4 * 344531.52293809, 5.0
    )
    f0_hz = math.sqrt(4 * 344531.52293809 / 80.0) / (2 * math.pi)  # 4 k: twice the frequency
    assert listener.modal[-1]["f0_hz"][0] == pytest.approx(f0_hz, rel=1e-9)


def test_bad_start_parameters_are_refused(ros_graph):
    with pytest.raises(InvalidParameterValueException, match="must be > 0"):
        ModelNode(context=ros_graph.context, parameter_overrides=[Parameter("k", value=0.0)])
    # matrices are checked together once all are declared
    refused = (InvalidParameterValueException, ParameterError)
    with pytest.raises(refused, match="singular"):
        ModelNode(
            context=ros_graph.context,
            parameter_overrides=[
                Parameter("model", value="matrix"),
                Parameter("mass_matrix", value=[1.0, 0.0, 0.0, 0.0]),
                Parameter("damping_matrix", value=[0.0, 0.0, 0.0, 0.0]),
                Parameter("stiffness_matrix", value=[1.0, 0.0, 0.0, 1.0]),
                Parameter("base_influence", value=[1.0, 1.0]),
            ],
        )
    with pytest.raises(refused, match="expected 4"):
        ModelNode(
            context=ros_graph.context,
            parameter_overrides=[
                Parameter("model", value="matrix"),
                Parameter("mass_matrix", value=[1.0, 0.0, 0.0, 1.0]),
                Parameter("damping_matrix", value=[0.0]),
            ],
        )


def test_digital_twin_follows_the_analyzer(ros_graph):
    listener = ros_graph.add(Listener(context=ros_graph.context))
    node = model_node(ros_graph, base_topic=imu_topic("portal"), follow_analyzer=True)
    talker = ros_graph.add(Node("fake_analyzer", context=ros_graph.context))  # root namespace
    pub = talker.create_publisher(ModalEstimate, "/busdoor/left/estimate", 10)
    assert ros_graph.spin_until(lambda: pub.get_subscription_count() > 0, 5.0)
    pub.publish(ModalEstimate(f0_hz=math.nan, zeta=math.nan, reason="warming up"))  # ignored
    pub.publish(ModalEstimate(f0_hz=9.8, zeta=0.05, quality="good"))
    assert ros_graph.spin_until(lambda: listener.modal and listener.modal[-1]["twin"], 5.0)
    modal = listener.modal[-1]
    assert modal["f0_hz"][0] == pytest.approx(9.8, rel=1e-12)
    assert modal["zeta"][0] == pytest.approx(0.05, rel=1e-12)
    assert node._model.params["m"] == 80.0
    assert ros_graph.spin_until(lambda: listener.info and listener.info[-1].twin, 5.0)
    info = listener.info[-1]
    assert (info.twin_f0_hz, info.twin_zeta) == (9.8, 0.05)
    assert info.f0_hz[0] == pytest.approx(9.8, rel=1e-12)


@pytest.mark.parametrize("kind,coord", [("2dof", "2"), ("2d", "y"), ("2d2dof", "1y")])
def test_every_model_in_the_node_equals_offline(ros_graph, kind, coord):
    """Callbacks driven directly (no spinning): the node's answer is core's simulate."""
    from rclpy.serialization import deserialize_message, serialize_message

    from busdoor_ros.nodes.common import make_imu

    node = model_node(
        ros_graph, model=kind, base_topic=imu_topic("portal"), output_coordinate=coord
    )
    sent = []
    node.pub.publish = lambda raw: sent.append(deserialize_message(raw, Imu).linear_acceleration.y)
    t = np.arange(300) / 256.0
    base = np.sin(2 * np.pi * 2.0 * t) + 0.3 * np.cos(2 * np.pi * 7.0 * t)
    for ti, b in zip(stamps_ns(t), base, strict=True):
        node._on_base(serialize_message(make_imu(int(ti), (0.0, b, 9.8), "busdoor_portal")))
    model = build(kind)
    offline = simulate(model, t, base_ms2=base).a[:, model.index(coord)]
    assert np.abs(np.array(sent) - offline).max() <= 1e-9 * np.abs(offline).max()
