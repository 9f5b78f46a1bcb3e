"""core.imu_cdr, the one in-place reader of serialized sensor_msgs/Imu, against rclpy's own
serialization for every frame_id length up to the 8-byte alignment twice over."""

from __future__ import annotations

import struct

import numpy as np
import pytest
from rclpy.serialization import deserialize_message, serialize_message
from sensor_msgs.msg import Imu

from busdoor_ros.core import imu_cdr
from busdoor_ros.nodes.common import make_imu


@pytest.mark.parametrize("n_chars", range(0, 18))
def test_stamp_and_acceleration_read_in_place_equal_rclpy(n_chars):
    msg = make_imu(1_700_000_000_123_456_789, (0.25, -9.80665, 1e-3), "f" * n_chars)
    msg.orientation.w = 7.0  # fields around the acceleration must not leak into it
    msg.linear_acceleration_covariance[0] = 5.0
    cdr = serialize_message(msg)
    assert imu_cdr.stamp_accel(cdr) == (1_700_000_000_123_456_789, 0.25, -9.80665, 1e-3)
    assert imu_cdr.header_stamp_ns(cdr) == 1_700_000_000_123_456_789
    patched = bytearray(cdr)  # model_node's writer: patch stamp and y in place, an Imu's still
    imu_cdr.write_stamp(patched, 1_800_000_000_000_000_007)
    imu_cdr.write_accel(patched, imu_cdr.accel_offset(patched) + 8, 4.5)
    back = deserialize_message(bytes(patched), Imu)
    assert (back.header.stamp.sec, back.header.stamp.nanosec) == (1_800_000_000, 7)
    assert back.header.frame_id == "f" * n_chars
    assert back.linear_acceleration.y == 4.5 and back.linear_acceleration.x == 0.25
    assert back.orientation.w == 7.0 and back.linear_acceleration_covariance[0] == 5.0


def test_other_encodings_and_sizes_are_left_to_the_deserialiser():
    cdr = serialize_message(make_imu(10, (1.0, 2.0, 3.0), "busdoor_left"))
    big_endian = b"\x00\x00" + cdr[2:]
    assert imu_cdr.stamp_accel(big_endian) is None
    assert imu_cdr.stamp_accel(cdr + b"\x00" * 8) is None  # not an Imu's size
    assert imu_cdr.stamp_accel(cdr[:12]) is None
    be_stamp = b"\x00\x00\x00\x00" + struct.pack(">iII", 3, 7, 0)
    assert imu_cdr.header_stamp_ns(be_stamp) == 3 * 10**9 + 7
    assert np.isfinite(imu_cdr.stamp_accel(cdr)[1:]).all()
