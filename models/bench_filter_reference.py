"""The reference side of `cargo bench -p oodtool-tests --bench filter_latency`:
one safety-filter step as a researcher would write it, vectorized numpy,
faiss and onnxruntime on the same dynamics graph, one thread each.

    python models/bench_filter_reference.py BUNDLE SURROGATE K CALLS TAU

BUNDLE holds the benchmark's bundle.json, dynamics.onnx and reference.npz
(the kNN reference successors `z_pred`, and states `z`, `u`). Each step
draws K uniform candidates, runs the dynamics on the reference control and
the candidates in one batch, scores the K + 1 transitions, and keeps the
reference at or below TAU or picks the lowest-scoring candidate.

SURROGATE is `knn` (mean distance to the 20 nearest reference successors,
faiss IndexFlatL2), `fm` (10 Euler steps of a conditional vector field,
width 128, 3 hidden layers, score 0.5 ||y||^2) or `ensemble` (10 diagonal
Gaussian members, width 64, 2 hidden layers, order-2 Jensen-Renyi
divergence), the networks of the fm and ensemble plugins' defaults with
random weights (the time does not depend on them), with the inputs
standardized as the plugins do. Prints one JSON object: the seconds of
each call.
"""

import json
import sys
import time

import numpy as np
import onnxruntime as ort

K_NEIGHBOURS = 20


def mlp_params(rng, sizes):
    return [(rng.uniform(-1, 1, (a, b)).astype(np.float32) / np.sqrt(a),
             np.zeros(b, np.float32)) for a, b in zip(sizes[:-1], sizes[1:])]


def silu(x):
    return x / (1.0 + np.exp(-x))


def mlp(params, x):
    for i, (w, b) in enumerate(params):
        x = x @ w + b
        if i < len(params) - 1:
            x = silu(x)
    return x


def knn_scorer(data):
    import faiss
    faiss.omp_set_num_threads(1)
    index = faiss.IndexFlatL2(data["z_pred"].shape[1])
    index.add(np.ascontiguousarray(data["z_pred"]))

    def score(z, u, zp):
        d, _ = index.search(zp, K_NEIGHBOURS)
        return np.sqrt(np.maximum(d, 0)).mean(axis=1)

    return score


def standardizer(data):
    cond = np.hstack([data["z"], data["u"]])
    return (cond.mean(0), cond.std(0) + 1e-6, data["z_pred"].mean(0), data["z_pred"].std(0) + 1e-6)


def fm_scorer(data, dz, du, width=128, depth=3, steps=10):
    params = mlp_params(np.random.default_rng(0), [2 * dz + 1 + du] + [width] * depth + [dz])
    c_mean, c_std, y_mean, y_std = standardizer(data)
    h = np.float32(1.0 / steps)

    def score(z, u, zp):
        cond = (np.hstack([z, u]) - c_mean) / c_std
        y = (zp - y_mean) / y_std
        for step in range(steps):
            s = np.full((len(y), 1), step * h, np.float32)
            y = y + h * mlp(params, np.hstack([y, s, cond]))
        return 0.5 * np.sum(y * y, axis=1)

    return score


def ensemble_scorer(data, dz, du, width=64, depth=2, members=10):
    rng = np.random.default_rng(0)
    stacked = [mlp_params(rng, [dz + du] + [width] * depth + [2 * dz]) for _ in range(members)]
    ws = [np.stack([m[layer][0] for m in stacked]) for layer in range(depth + 1)]
    bs = [np.stack([m[layer][1] for m in stacked])[:, None, :] for layer in range(depth + 1)]
    c_mean, c_std, _, _ = standardizer(data)

    def score(z, u, zp):
        x = (np.hstack([z, u]) - c_mean) / c_std
        out = np.broadcast_to(x, (members,) + x.shape)
        for layer in range(depth + 1):
            out = np.matmul(out, ws[layer]) + bs[layer]
            if layer < depth:
                out = silu(out)
        mean = out[..., :dz].transpose(1, 0, 2)
        raw = out[..., dz:].transpose(1, 0, 2)
        log_var = -8.0 + np.logaddexp(0.0, raw + 8.0)
        var = np.exp(log_var)
        s = var[:, :, None, :] + var[:, None, :, :]
        diff = mean[:, :, None, :] - mean[:, None, :, :]
        terms = (-0.5 * np.sum(np.log(s) + diff * diff / s, axis=-1)).reshape(len(x), -1)
        top = terms.max(axis=1, keepdims=True)
        lse = top[:, 0] + np.log(np.exp(terms - top).sum(axis=1))
        return -(lse - 2.0 * np.log(members)) - np.mean(np.sum(0.5 * (np.log(2.0) + log_var), axis=-1), axis=1)

    return score


def main():
    bundle, surrogate = sys.argv[1], sys.argv[2]
    k, calls, tau = int(sys.argv[3]), int(sys.argv[4]), float(sys.argv[5])
    manifest = json.load(open(f"{bundle}/bundle.json"))
    low = np.array(manifest["control"]["low"], dtype=np.float32)
    high = np.array(manifest["control"]["high"], dtype=np.float32)
    opts = ort.SessionOptions()
    opts.intra_op_num_threads = 1
    opts.inter_op_num_threads = 1
    dyn = ort.InferenceSession(f"{bundle}/{manifest['dynamics']['file']}", opts,
                               providers=["CPUExecutionProvider"])
    data = np.load(f"{bundle}/reference.npz")
    states, controls = data["z"], data["u"]
    dz, du = states.shape[1], controls.shape[1]
    score = {"knn": lambda: knn_scorer(data),
             "fm": lambda: fm_scorer(data, dz, du),
             "ensemble": lambda: ensemble_scorer(data, dz, du)}[surrogate]()

    def step(c):
        z, u_ref = states[c % len(states)], controls[c % len(states)]
        rng = np.random.default_rng(c)
        cands = (low + (high - low) * rng.random((k, du))).astype(np.float32)
        us = np.vstack([u_ref[None], cands])
        zs = np.repeat(z[None], k + 1, axis=0)
        zp = dyn.run(None, {"z": zs, "u": us})[0]
        scores = score(zs, us, zp)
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
