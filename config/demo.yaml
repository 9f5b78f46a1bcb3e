# `busdoor demo`'s graph: the bundled sample replayed flat out through the thesis' door model
# (one base-excited SDOF per door leaf), the analyzer and the gap node. The demo builds it as
# `graph --config config/demo.yaml` and the launch file (config:=...) do, and adds reporters
# that print what arrived; its --recording and --rate-factor override the replay's section.

busdoor_graph:
  ros__parameters:
    source: replay
    nodes:
      - model_node:model_left    # kind:name, each name with its own section below
      - model_node:model_right
      - analyzer_node
      - gap_node
    executor: events
    namespace: /busdoor

/**/replay_node:
  ros__parameters:
    recording: ""         # '' = bundled sample (busdoor demo --recording overrides)
    rate_factor: 0.0      # as fast as the graph takes it (busdoor demo --rate-factor overrides)

/**/model_left:           # the thesis' SDOF (m = 80 kg, k = 344531.52 N/m, c = 670 N s/m)
  ros__parameters:
    base_topic: portal/imu
    output_sensor: left

/**/model_right:
  ros__parameters:
    base_topic: portal/imu
    output_sensor: right

/**/gap_node:
  ros__parameters:
    update_period_s: 1.0  # a diagnosis every second: the demo's replay lasts seconds
