# One process for the whole suite: `graph` (or `ros2 run busdoor_ros graph`) reads this file.
# It is a plain ROS 2 parameter file: each node takes its own section, so the same file also
# configures separate processes (`ros2 run busdoor_ros analyzer_node --ros-args --params-file ...`).
# Parameters a node does not declare are ignored.

busdoor_graph:            # what runs (read by the graph runner only)
  ros__parameters:
    source: replay        # replay (bundled sample or a recording) | driver (serial accelerometer)
    drivers: [driver_node]  # driver node names, one per serial port, each with a section below
    nodes: [analyzer_node, model_node, gap_node, recorder_node]
    executor: events      # events (7 x real time flat out on 2 cores) | single_threaded (1.8 x)
                          # | multi_threaded (0.44 x, can stall): bench/bench_soak.py --executor
    threads: 4            # multi_threaded only: threads, 0 = one per CPU
    exit_when_done: false # replay: shut down (recorder flushed) once the replay has finished
    namespace: /busdoor   # of every node: topics resolve below it (one namespace per bus or
                          # door pair); `-r __ns:=/bus7` on the command line overrides it

/**/replay_node:
  ros__parameters:
    recording: ""         # '' = bundled sample; a CSV, rosbag2 dir, .mcap, .db3 or ROS 1 .bag
    topics: ""            # another driver's bag: portal=/imu_front/data,left=/door_l/imu,...
    axes: ""              # sensor axis along the door normal, with sign: left=-x,right=z
    rate_factor: 1.0      # x real time; 0 = as fast as the subscribers take it
    loop: true

# On the bus: one logger printing `time_s, portal x,y,z, left x,y,z, right x,y,z` in g.
# One port per sensor instead: drivers: [driver_portal, driver_left, driver_right] and one
# section each with its own port and sensors: [portal] etc.
/**/driver_node:
  ros__parameters:
    port: /dev/busdoor-accel   # the udev symlink (deploy/99-busdoor-serial.rules)
    baud: 115200
    sensors: [portal, left, right]
    time_field: s         # us | ms | s | none (stamps from arrival time at rate_hz)
    units: g
    range_max: 16.0       # sensor full scale in `units`; beyond it a sample is a fault
    rate_hz: 256.0
    silence_s: 1.0
    reconnect_s: 0.5
    frame_prefix: busdoor_ # header.frame_id = busdoor_<sensor> (REP 145; config/frames.yaml)
    accel_stddev_ms2: 0.0  # sensor noise std dev [m/s^2] -> covariance diagonal; 0 = unknown

/**/analyzer_node:
  ros__parameters:
    sensors: [portal, left, right]
    reference_sensor: portal
    window_s: 60.0
    hop_s: 1.0
    baseline_f0_hz: 10.44

/**/model_node:
  ros__parameters:
    model: sdof
    base_topic: portal/imu      # relative: the portal of this namespace (bus)
    output_sensor: left
    fs_hz: 256.0

/**/recorder_node:
  ros__parameters:
    directory: ~/busdoor_bags   # the service sets /var/lib/busdoor/bags
    topics: [portal/imu, left/imu, right/imu]  # relative; the bags name them absolutely
    split_duration_s: 600.0     # 10 min of data per split
    split_size_mb: 0.0          # 0 = no size limit
    chunk_s: 1.0                # a crash or power cut loses at most about this much data
    max_splits: 0
    max_total_mb: 20000.0       # keep ~20 GB, oldest splits deleted first
