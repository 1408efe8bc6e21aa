"""The reference side of `cargo bench -p oodtool-tests --bench world_model`:
the same encode and control-Jacobian computation in onnxruntime's Python API.

    python models/bench_reference.py BUNDLE N_STEPS REPEATS

Prints one JSON line: seconds per pass (median over REPEATS) for `encode`
(encoder over N steps, then dynamics on N transitions) and for `jacobian`
(the JVP graph along each control basis vector for N transitions), with
batches of 1024 and one intra-op thread, as the Rust side runs them.
"""

import json
import statistics
import sys
import time

import numpy as np
import onnxruntime as ort

BATCH = 1024


def session(path):
    opts = ort.SessionOptions()
    opts.intra_op_num_threads = 1
    opts.inter_op_num_threads = 1
    return ort.InferenceSession(path, opts, providers=["CPUExecutionProvider"])


def main():
    bundle, n, repeats = sys.argv[1], int(sys.argv[2]), int(sys.argv[3])
    manifest = json.load(open(f"{bundle}/bundle.json"))
    obs_dim = manifest["observations"][0]["shape"][0]
    du = manifest["control"]["dim"]
    enc, dyn, jvp = (session(f"{bundle}/{manifest[g]['file']}") for g in ("encoder", "dynamics", "jvp"))
    rng = np.random.default_rng(0)
    obs = rng.normal(size=(n, obs_dim)).astype(np.float32)
    u = rng.uniform(-1, 1, size=(n, du)).astype(np.float32)

    def encode():
        zs = [enc.run(None, {"obs": obs[i:i + BATCH]})[0] for i in range(0, n, BATCH)]
        z = np.concatenate(zs)
        preds = [dyn.run(None, {"z": z[i:i + BATCH], "u": u[i:i + BATCH]})[0] for i in range(0, n, BATCH)]
        return z, np.concatenate(preds)

    z, _ = encode()

    def jacobian():
        out = np.zeros(n, dtype=np.float64)
        for i in range(0, n, BATCH):
            zb, ub = z[i:i + BATCH], u[i:i + BATCH]
            for j in range(du):
                v = np.zeros_like(ub)
                v[:, j] = 1.0
                t = jvp.run(None, {"z": zb, "u": ub, "v": v})[1]
                out[i:i + BATCH] += (t.astype(np.float64) ** 2).sum(axis=1)
        return out

    def timed(f):
        times = []
        for _ in range(repeats):
            t0 = time.perf_counter()
            f()
            times.append(time.perf_counter() - t0)
        return statistics.median(times)

    print(json.dumps({"encode": timed(encode), "jacobian": timed(jacobian), "n": n}))


if __name__ == "__main__":
    main()
