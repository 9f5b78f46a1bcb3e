"""The wire layout of a serialized sensor_msgs/Imu (CDR), read and patched in place.

After the 4-byte encapsulation header (0x0001 = little endian): header.stamp sec (int32) and
nanosec (uint32), frame_id (uint32 length with the NUL, then the chars), padding to 8 bytes
counted from byte 4, then doubles: orientation (4), its covariance (9), angular velocity (3),
its covariance (9), linear acceleration (3), its covariance (9). Reading the stamp and the
acceleration here costs ~1 us, a full deserialisation ~50 us. One module for every reader
(bags, the analyzer's and the model's subscriptions, the recorder) and the model's writer.
"""

from __future__ import annotations

import struct

LITTLE_ENDIAN = 1  # byte 1 of the encapsulation header
_STAMP = {"<": struct.Struct("<iII"), ">": struct.Struct(">iII")}
_XYZ = struct.Struct("<3d")
_SEC_NANOSEC = struct.Struct("<iI")  # header.stamp of a little-endian Imu, at byte 4
_DOUBLE = struct.Struct("<d")
_DOUBLES_BEFORE_ACCEL = 4 + 9 + 3 + 9
_DOUBLES_TOTAL = _DOUBLES_BEFORE_ACCEL + 3 + 9


def _doubles_start(n_frame_chars: int) -> int:
    """Byte offset of the first double (orientation.x) for a frame_id of that length (+NUL)."""
    return 4 + ((12 + n_frame_chars + 7) & ~7)


def accel_offset(cdr) -> int:
    """Byte offset of linear_acceleration.x in this little-endian Imu (y at +8, z at +16)."""
    n_frame_chars = struct.unpack_from("<I", cdr, 12)[0]
    return _doubles_start(n_frame_chars) + 8 * _DOUBLES_BEFORE_ACCEL


def header_stamp_ns(cdr) -> int:
    """std_msgs/Header stamp of a serialized message whose first field is a header (Imu)."""
    endian = "<" if cdr[1] == LITTLE_ENDIAN else ">"
    sec, nanosec, _ = _STAMP[endian].unpack_from(cdr, 4)
    return sec * 1_000_000_000 + nanosec


def stamp_accel(cdr) -> tuple[int, float, float, float] | None:
    """(stamp ns, linear acceleration x, y, z) of a little-endian Imu; None for any other
    encoding or a size that is not an Imu's (then deserialise it the ordinary way)."""
    if len(cdr) < 16 or cdr[0] != 0 or cdr[1] != LITTLE_ENDIAN:
        return None
    sec, nanosec, n_frame_chars = _STAMP["<"].unpack_from(cdr, 4)
    start = _doubles_start(n_frame_chars)
    if len(cdr) != start + 8 * _DOUBLES_TOTAL:
        return None
    x, y, z = _XYZ.unpack_from(cdr, start + 8 * _DOUBLES_BEFORE_ACCEL)
    return sec * 1_000_000_000 + nanosec, x, y, z


def write_stamp(cdr: bytearray, stamp_ns: int) -> None:
    """Set header.stamp of a little-endian serialized Imu in place."""
    _SEC_NANOSEC.pack_into(cdr, 4, *divmod(stamp_ns, 1_000_000_000))


def write_accel(cdr: bytearray, offset: int, value: float) -> None:
    """Set one linear-acceleration double in place: offset = accel_offset(cdr) + 8 * axis."""
    _DOUBLE.pack_into(cdr, offset, value)
