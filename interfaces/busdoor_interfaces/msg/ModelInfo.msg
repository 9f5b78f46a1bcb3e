# Modal properties of the model a model_node simulates (model_node, model/<sensor>/info, latched).

std_msgs/Header header         # stamp: the node clock when the model was (re)built
string sensor                  # the door sensor whose response the model predicts
string model                   # sdof | 2dof | 2d | 2d2dof | matrix
string mode                    # base (base-excited by an Imu topic) | forced
string[] param_names           # physical parameters, e.g. m, k, c
float64[] param_values         # their values [kg, N/m, N s/m]
string[] coords                # the model's coordinates
float64[] f0_hz                # undamped natural frequencies, lowest first [Hz]
float64[] zeta                 # damping ratios of the decoupled modes [-]
float64[] pole_f0_hz           # |p| / 2 pi of the poles with Im p >= 0 [Hz]
float64[] pole_zeta            # -Re p / |p| of those poles [-]
bool classical_damping         # C M^-1 K symmetric: the undamped modes decouple the damping
bool twin                      # following the analyzer (digital twin)
float64 twin_f0_hz             # the twin's f0 [Hz]; NaN when not following
float64 twin_zeta              # the twin's zeta [-]; NaN when not following
