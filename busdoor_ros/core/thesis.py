"""The thesis' door leaf (shared/seed, ch. 3.2, 5.1-5.2): the one home of its numbers.

The simulator's default leaf, the sdof model's defaults, the gap's thesis baseline, the fleet
simulator and the nodes' defaults all read these. Only ratios to the mass are identifiable from
accelerations, so the mass is an assumption every fit states.
"""

from __future__ import annotations

import math

LEAF_MASS_KG = 80.0  # ch. 3.2
# eq. 5.4; app. A's code: m (2 pi f0)^2, f0 the mean of the two doors' FFT peaks
LEAF_STIFFNESS_N_PER_M = 344531.52293809
LEAF_DAMPING_NS_PER_M = 670.0  # ch. 5.2, by trial and error
LEAF_F0_HZ = math.sqrt(LEAF_STIFFNESS_N_PER_M / LEAF_MASS_KG) / (2 * math.pi)  # 10.44 Hz
FORCE_N = 25.0  # ch. 5.2: the harmonic force's amplitude
FORCE_OMEGA_RAD_S = 10.73  # ch. 5.1: its angular frequency
