"""compute_profiles with and without the max_ep bound: CPU time on 2e6 synthetic rows.

    python benchmarks/bench_profiles_ep_bound.py      (BENCHMARKS.md, Profiles, session 20)
"""
import logging
import time

import numpy as np

from granshear.measure.profiles import compute_profiles, synthetic_tracks

logging.disable(logging.WARNING)
tr, truth = synthetic_tracks(n_frames=2000, grains_per_row=100, with_ep=True, sigma=0.3,
                             rng=np.random.default_rng(1))
kw = dict(center=truth["center"], inner_radius=truth["inner_radius"], grain_diameter=50.0,
          y_max=10, n_boot=20, rng=1, noise_source="ep")
for bound in (0.1, None):
    ts = []
    for _ in range(5):
        t0 = time.process_time()
        compute_profiles(tr, max_ep=bound, **kw)
        ts.append(time.process_time() - t0)
    print(f"max_ep={bound}: {len(tr)} rows, best of 5 CPU {min(ts):.3f} s")
