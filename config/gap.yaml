# gap_node: the sim-to-real gap on a rolling window (docs/gap.md).
/**/gap_node:
  ros__parameters:
    sensors: ["portal", "left", "right"]  # portal first, then the door leaves (read-only)
    window_s: 60.0         # rolling window, s
    min_window_s: 30.0     # first diagnosis once this much data is in, s
    update_period_s: 10.0  # wall time between diagnoses, s
    n_blocks: 6            # interleaved train / held-out blocks per window (even)
    margin_rel: 0.05       # held-out improvement an effect needs to be named (relative)
    nice: 10               # the diagnosis worker runs this much nicer: the live nodes come first
