# The sim-to-real gap of the latest rolling window (gap_node, gap/diagnosis).
# Gaps are the residual energy of the held-out door acceleration over its energy: 0 = perfect.

std_msgs/Header header         # stamp: the node clock when the diagnosis finished; frame_id: the portal's frame
string verdict                 # explained | unexplained | none ... ('' when the diagnosis gives none)
string effect                  # the chosen effect ('none' if none)
string baseline                # base | thesis
float64 gap_before             # held-out gap of the baseline [-]
float64 gap_after              # ... with the chosen effect added [-]
float64 gap_floor              # gap expected from sensor noise alone [-]; NaN when not estimated
float64 unexplained_share      # share of the gap no candidate explains [-]; NaN when not estimated
string[] effects               # every candidate, best first
float64[] effect_gaps          # held-out gap with each candidate [-]
float64[2] band_hz             # frequency band holding most of the gap [Hz]; NaN when none
float64 band_share             # its share of the gap [-]
float64 window_s               # length of the diagnosed window [s]
