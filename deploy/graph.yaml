# The graph as the systemd unit runs it (deploy/busdoor.service): install as
# /etc/busdoor/graph.yaml. Everything written goes below /var/lib/busdoor (the unit's
# StateDirectory and only ReadWritePaths; ProtectHome= hides ~, so ~/busdoor_bags cannot work).
# Parameters that change what a sample means are read-only while running; set
# driver_node.allow_reconfigure: true only on a trusted network (see docs/security.md).

busdoor_graph:
  ros__parameters:
    source: driver
    drivers: [driver_node]
    nodes: [analyzer_node, model_node, gap_node, recorder_node]
    executor: events
    threads: 4
    exit_when_done: false

/**/replay_node:
  ros__parameters:
    recording: ""                       # bundled sample (graph --source replay, for a check)
    allowed_roots: [/var/lib/busdoor]   # a recording to replay must lie below this
    rate_factor: 1.0
    loop: true

/**/driver_node:
  ros__parameters:
    port: /dev/busdoor-accel   # the udev symlink (deploy/99-busdoor-serial.rules)
    baud: 115200
    sensors: [portal, left, right]
    time_field: s
    units: g
    range_max: 16.0
    rate_hz: 256.0
    silence_s: 1.0
    reconnect_s: 0.5
    allow_reconfigure: false   # units / range_max fixed while running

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
    base_topic: /busdoor/portal/imu
    output_sensor: left
    fs_hz: 256.0

/**/recorder_node:
  ros__parameters:
    directory: /var/lib/busdoor/bags
    allowed_roots: [/var/lib/busdoor]
    topics: [/busdoor/portal/imu, /busdoor/left/imu, /busdoor/right/imu]
    split_duration_s: 600.0
    split_size_mb: 0.0
    chunk_s: 1.0               # a crash or power cut loses at most about this much data
    max_splits: 0
    max_total_mb: 20000.0      # retention: also what frees space when the disk fills
