"""quiet_on_shutdown: a callback a signal's shutdown overtakes ends quietly; on a live context
every failure propagates (real rclpy context, node and publisher)."""

from __future__ import annotations

import pytest
import rclpy
from rclpy._rclpy_pybind11 import RCLError
from std_msgs.msg import String

from busdoor_ros.nodes.common import quiet_on_shutdown


class _Talker:
    def __init__(self, context):
        self.context = context
        self.node = rclpy.create_node("talker", context=context)
        self.pub = self.node.create_publisher(String, "chatter", 10)
        self.sent = 0

    @quiet_on_shutdown
    def publish(self, fail: bool = False) -> None:
        if fail:
            raise ValueError("a real failure")
        self.pub.publish(String(data="hi"))
        self.sent += 1


def test_a_publish_on_a_shut_down_context_ends_quietly_and_a_live_failure_propagates():
    context = rclpy.Context()
    rclpy.init(context=context)
    talker = _Talker(context)
    talker.publish()
    assert talker.sent == 1
    with pytest.raises(ValueError, match="a real failure"):
        talker.publish(fail=True)
    context.shutdown()  # what rclpy's signal thread does on SIGINT
    with pytest.raises(RCLError, match="context is invalid"):  # unguarded, it fails
        talker.pub.publish(String(data="hi"))
    talker.publish()  # guarded: no exception, nothing sent
    assert talker.sent == 1
    talker.node.destroy_node()
