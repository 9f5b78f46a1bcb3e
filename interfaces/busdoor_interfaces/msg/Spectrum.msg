# The spectra of one door leaf over the analysis window (analyzer_node, <door>/spectrum).

std_msgs/Header header               # stamp: the window's end in data time; frame_id: the door sensor's frame
string sensor                        # door sensor name
float64[] freq_hz                    # frequency of each bin [Hz]
float64[] psd_m2s4_per_hz            # door acceleration PSD [(m/s^2)^2/Hz]
float64[] transmissibility_abs       # |transmissibility| portal -> door [-]; empty without a reference
