# The three accelerometer frames (REP 103 axes: x out of the bus, y towards the front, z up),
# relative to `parent`, a frame at floor level in the middle of the door portal. An example:
# measure the positions on your bus. launch/busdoor.launch.py publishes them as static
# transforms (static_tf:=true); the frame ids must match the nodes' frame_prefix + sensor.
frames:
  parent: busdoor_door_portal
  sensors:
    portal: {frame_id: busdoor_portal, xyz_m: [0.0, 0.0, 2.05], rpy_rad: [0.0, 0.0, 0.0]}  # top centre of the portal
    left:   {frame_id: busdoor_left,   xyz_m: [0.0, 0.30, 0.05], rpy_rad: [0.0, 0.0, 0.0]}  # bottom centre, left leaf
    right:  {frame_id: busdoor_right,  xyz_m: [0.0, -0.30, 0.05], rpy_rad: [0.0, 0.0, 0.0]} # bottom centre, right leaf
