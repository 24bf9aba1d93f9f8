#!/usr/bin/env python3
"""scipy's gaussian_filter1d (sigma 2, truncate 4, mode 'reflect'), the smoothing of the
transition detector (FlowHOI supplementary Sec. C, step 1), on a long and a short signal.

    pip install numpy scipy
    python3 scripts/make_transition_fixtures.py     # from the repository root
"""
import os

import numpy as np
from scipy.ndimage import gaussian_filter1d

rng = np.random.default_rng(5)
out = {}
for name, n in (("long", 40), ("short", 5)):
    x = rng.normal(0, 1, n)
    out[f"{name}_x"] = x
    out[f"{name}_y"] = gaussian_filter1d(x, 2.0)
np.savez(os.path.join("crates", "data", "tests", "fixtures", "gaussian.npz"), **out)
