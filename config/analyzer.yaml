# analyzer_node parameters (ros2 run busdoor_ros analyzer_node --ros-args --params-file config/analyzer.yaml)
# Read-only ones need a restart; baseline_f0_hz, f0_warn_band_rel, delay_warn_s, stale_timeout_s change live.
/**/analyzer_node:
  ros__parameters:
    sensors: [portal, left, right]    # /busdoor/<sensor>/imu
    reference_sensor: portal          # input of the transmissibility fit; '' = output-only
    axis: "y"                         # the door's useful axis (thesis ch. 3.2)
    window_s: 60.0                    # analysis window [s]
    hop_s: 1.0                        # one estimate per hop of data time [s]
    min_window_s: 20.0                # first estimate after this much data [s]
    fs_hz: 0.0                        # 0 = derive the sample rate from the stamps
    highpass_hz: 0.3                  # Butterworth high-pass against gravity and drift [Hz]
    highpass_order: 4
    bandpass_hz: [0.0, 0.0]           # optional band-pass [low, high] Hz; 0, 0 = off
    bandpass_order: 4
    decimate: 1                       # >1: anti-alias low-pass, keep every n-th sample
    search_band_hz: [0.0, 0.0]        # where the eigenfrequency may be [Hz]; [0, 0]: 1 Hz - 0.4 fs
    excitation_band_hz: [0.5, 5.0]    # where the road / body excitation peak is [Hz]
    input_model: continuous           # portal between samples: continuous | foh
    clip_level_ms2: 0.0               # sensor full scale in m/s^2 (0 = unknown: flat tops only)
    max_gap_fraction: 0.02            # more missing in a window: ERROR, no estimate
    baseline_f0_hz: 10.44             # healthy f0 (thesis ch. 5.1); 0 = no drift check
    f0_warn_band_rel: 0.05            # WARN when |f0 - baseline| > 5 % of baseline
    delay_warn_s: 0.002               # WARN when a door sensor lags or leads the portal by more [s]
    stale_timeout_s: 3.0              # STALE after this long without messages [s]
    frame_prefix: busdoor_            # estimates' frame_id: <frame_prefix><door> (REP 145)
