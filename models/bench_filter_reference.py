"""The reference side of `cargo bench -p oodtool-tests --bench filter_latency`:
one kNN safety-filter step as a researcher would write it, with numpy,
faiss and onnxruntime on the same dynamics graph, one thread each.

    python models/bench_filter_reference.py BUNDLE K CALLS TAU

BUNDLE holds the benchmark's bundle.json, dynamics.onnx and reference.npz
(the kNN reference successors `z_pred`, and states `z`, `u`). Each step
draws K uniform candidates, runs the dynamics on the reference control and
the candidates in one batch, takes the mean distance to the 20 nearest
reference successors, keeps the reference at or below TAU or picks the
lowest-scoring candidate. Prints one JSON object: the seconds of each call.
"""

import json
import sys
import time

import faiss
import numpy as np
import onnxruntime as ort

K_NEIGHBOURS = 20


def main():
    bundle, k, calls, tau = sys.argv[1], int(sys.argv[2]), int(sys.argv[3]), float(sys.argv[4])
    manifest = json.load(open(f"{bundle}/bundle.json"))
    low = np.array(manifest["control"]["low"], dtype=np.float32)
    high = np.array(manifest["control"]["high"], dtype=np.float32)
    opts = ort.SessionOptions()
    opts.intra_op_num_threads = 1
    opts.inter_op_num_threads = 1
    dyn = ort.InferenceSession(f"{bundle}/{manifest['dynamics']['file']}", opts,
                               providers=["CPUExecutionProvider"])
    data = np.load(f"{bundle}/reference.npz")
    faiss.omp_set_num_threads(1)
    index = faiss.IndexFlatL2(data["z_pred"].shape[1])
    index.add(np.ascontiguousarray(data["z_pred"]))
    states, controls = data["z"], data["u"]

    def step(c):
        z, u_ref = states[c % len(states)], controls[c % len(states)]
        rng = np.random.default_rng(c)
        cands = (low + (high - low) * rng.random((k, len(low)))).astype(np.float32)
        us = np.vstack([u_ref[None], cands])
        zs = np.repeat(z[None], k + 1, axis=0)
        zp = dyn.run(None, {"z": zs, "u": us})[0]
        d, _ = index.search(zp, K_NEIGHBOURS)
        scores = np.sqrt(np.maximum(d, 0)).mean(axis=1)
        if scores[0] <= tau:
            return u_ref
        return cands[int(np.argmin(scores[1:]))]

    for c in range(20):
        step(c)
    seconds = []
    for c in range(calls):
        t0 = time.perf_counter()
        step(c)
        seconds.append(time.perf_counter() - t0)
    print(json.dumps({"seconds": seconds}))


if __name__ == "__main__":
    main()
