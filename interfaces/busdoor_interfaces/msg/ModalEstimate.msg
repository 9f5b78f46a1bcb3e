# One door leaf's modal estimate over one analysis window (analyzer_node, <door>/modal).
# A value without an estimate is NaN (its interval too); `reason` then says why.

std_msgs/Header header         # stamp: the window's end in data time; frame_id: the door sensor's frame
string sensor                  # door sensor name (left, right, ...)
string mode                    # reference (portal as input) | output-only
string method                  # estimator used
float64 window_s               # length of the analysed window [s]
float64 fs_hz                  # sample rate of the window [Hz]

float64 f0_hz                  # undamped eigenfrequency [Hz]
float64[2] f0_hz_ci95          # its 95 % interval [Hz] (low, high)
float64 zeta                   # damping ratio [-]
float64[2] zeta_ci95           # its 95 % interval [-]
float64 delay_s                # portal -> door delay [s]; NaN when not estimated
float64[2] delay_s_ci95        # its 95 % interval [s]
float64 excitation_hz          # dominant excitation peak [Hz]
float64[2] excitation_hz_band  # its -3 dB band [Hz]
float64 rms_ms2                # RMS of the analysed axis [m/s^2]
float64 snr                    # search-band power over the noise floor [-]
float64 gof_stat               # goodness-of-fit statistic of the fit (~1 when the model fits)
float64 gof_p                  # its p value; below gof_alpha (with gof_stat > gof_min_stat): suspect

string quality                 # good | uncertain | suspect | no-signal | fault
string reason                  # why there is no (or only an uncertain) estimate; '' when good
