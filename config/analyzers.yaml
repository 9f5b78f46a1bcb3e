# diagnostic_aggregator (apt: ros-jazzy-diagnostic-aggregator) for busdoor_ros' /diagnostics:
#   ros2 run diagnostic_aggregator aggregator_node --ros-args --params-file config/analyzers.yaml
# Every busdoor node publishes at 1 Hz (wall clock) statuses named
# `<namespace>/<node name>: <task>` (e.g. `busdoor/analyzer_node: left`, `bus7/driver_node:
# serial /dev/busdoor-accel`), so an item older than `timeout` s means the node is gone.
# `contains` matches the node whatever its namespace (bus); `driver_` every driver name.
analyzers:
  ros__parameters:
    path: Busdoor
    sources:
      type: diagnostic_aggregator/GenericAnalyzer
      path: Sensors
      contains: ['driver_', 'replay_node:']
      timeout: 5.0
    analyzer:
      type: diagnostic_aggregator/GenericAnalyzer
      path: Analyzer
      contains: ['analyzer_node:']
      timeout: 5.0
    model:
      type: diagnostic_aggregator/GenericAnalyzer
      path: Model
      contains: ['model_node:']
      timeout: 5.0
    gap:
      type: diagnostic_aggregator/GenericAnalyzer
      path: Gap
      contains: ['gap_node:']
      timeout: 5.0
    recorder:
      type: diagnostic_aggregator/GenericAnalyzer
      path: Recorder
      contains: ['recorder_node:']
      timeout: 5.0
