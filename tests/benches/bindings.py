"""Times Filter.filter through the Python package: `calls` steps at K
uniform candidates, after a warm-up; prints the per-call times in
nanoseconds, one per line, for the bindings benchmark.

usage: bindings.py BUNDLE DETECTOR PLUGIN_DIR Z U_REF K CALLS
"""

import sys
import time

import numpy as np

import oodtool

bundle, detector, plugins, z, u, k, calls = sys.argv[1:]
f = oodtool.Filter.open(bundle, detector, plugin_dirs=[plugins])
z = np.array([float(v) for v in z.split(",")], np.float32)
u = np.array([float(v) for v in u.split(",")], np.float32)
k, calls = int(k), int(calls)
out = []
for c in range(calls + 100):
    cands = oodtool.Uniform(k, seed=c)
    t0 = time.perf_counter_ns()
    f.filter(z, u, cands, 0.1)
    t1 = time.perf_counter_ns()
    if c >= 100:
        out.append(t1 - t0)
print("\n".join(map(str, out)))
