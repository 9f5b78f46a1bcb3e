"""config/foxglove_layout.json and config/plotjuggler_layout.xml plot fields that exist: every
path names a topic our nodes publish and a numeric field (array index in range) of its type."""

from __future__ import annotations

import json
import re
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
NUMERIC = {"double", "float", "int8", "int16", "int32", "int64", "uint8", "uint16", "uint32",
           "uint64"}


def _field_type(msg_class, field: str) -> str:
    """The rosidl type of `field` ('f0_hz', 'f0_hz_ci95[1]'); fails on a missing field."""
    match = re.fullmatch(r"(\w+)(?:\[(\d+)\])?", field)
    name, index = match.group(1), match.group(2)
    types = msg_class.get_fields_and_field_types()
    assert name in types, f"{msg_class.__name__} has no field {name}"
    kind = types[name]
    if index is None:
        return kind
    array = re.fullmatch(r"(\w+)\[(\d+)\]", kind)
    assert array and int(index) < int(array.group(2)), f"{field}: not within {kind}"
    return array.group(1)


@pytest.fixture(scope="module")
def published():
    """topic -> message class of what analyzer_node and gap_node publish (default namespace)."""
    import rclpy
    from rclpy.context import Context

    from busdoor_ros.nodes.analyzer_node import AnalyzerNode
    from busdoor_ros.nodes.gap_node import GapNode

    context = Context()
    rclpy.init(context=context)
    nodes = [AnalyzerNode(context=context), GapNode(context=context)]
    try:
        yield {p.topic_name: p.msg_type for n in nodes for p in n.publishers}
    finally:
        for node in nodes:
            node.destroy_node()
        context.try_shutdown()


def _check(published, topic: str, field: str, numeric: bool) -> None:
    assert topic in published, f"{topic}: no node publishes it"
    kind = _field_type(published[topic], field)
    assert not numeric or kind in NUMERIC, f"{topic} {field}: {kind} is not a number"


def test_foxglove_plots_name_published_numeric_fields(published):
    layout = json.loads((ROOT / "config" / "foxglove_layout.json").read_text())
    panels = layout["configById"]
    checked = 0
    for panel_id, config in panels.items():
        for path in config.get("paths", []):
            topic, field = path["value"].split(".", 1)
            _check(published, topic, field, numeric=panel_id.startswith("Plot!"))
            checked += 1
        if "topicPath" in config:
            assert config["topicPath"] in published
    assert checked >= 20
    used = set(re.findall(r'"((?:Plot|RawMessages|DiagnosticSummary|StateTransitions)![^"]+)"',
                          json.dumps(layout["layout"])))
    assert used == set(panels)  # every panel is placed, and only those


def test_plotjuggler_curves_name_published_numeric_fields(published):
    root = ET.parse(ROOT / "config" / "plotjuggler_layout.xml").getroot()
    curves = [c.get("name") for c in root.iter("curve")]
    assert len(curves) >= 20
    for name in curves:
        topic, field = name.rsplit("/", 1)
        _check(published, topic, field, numeric=True)
    subscribed = {t.get("name") for t in root.iter("topic")}
    assert subscribed == {name.rsplit("/", 1)[0] for name in curves}
