# model_node: the thesis' door model simulated live (docs/models.md).
# Default: the SDOF of ch. 5 (m = 80 kg, k = 344531.52 N/m, c = 670 N s/m) forced by
# F cos(omega t) with F = 25 N, omega = 10.73 rad/s. Set base_topic to portal/imu (relative: this namespace's portal) to
# excite it with the measured portal instead (then F/omega/forcing are unused).
/**/model_node:
  ros__parameters:
    model: sdof            # sdof | 2dof | 2d | 2d2dof | matrix  (read-only: restart to change)
    m: 80.0                # kg
    k: 344531.52293809     # N/m (ch. 5: m (2 pi f0)^2, f0 = 10.44 Hz)
    c: 670.0               # N s/m (ch. 5, zeta = 0.064)
    base_topic: ""         # "" = forced by a timer; "portal/imu" = base-excited
    forcing: periodic      # free | constant | periodic (forced mode)
    F: 25.0                # N
    omega: 10.730746216426404  # rad/s (the road's 1.7 Hz)
    fs_hz: 256.0           # timer rate, and the input rate assumed in base mode
    hold: foh              # foh (input linear between samples) | zoh (held)
    output_sensor: left    # publishes /busdoor/model/left/imu
    output_coordinate: u   # u (sdof), 1|2 (2dof), x|y (2d), 1x|2x|1y|2y (2d2dof)
    follow_analyzer: false # digital twin: track <analyzer_sensor>/estimate
    analyzer_sensor: left
    twin_tolerance: 0.002  # relative change that makes the twin switch
