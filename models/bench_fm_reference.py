"""JAX reference for `cargo bench -p oodtool-tests --bench surrogates`: the
flow-matching proxy score (L Euler steps of a SiLU MLP vector field) for a
batch of candidates, jitted, on the CPU.

    python models/bench_fm_reference.py DZ DU WIDTH DEPTH STEPS BATCH REPEATS

Prints one JSON line: median seconds per scoring call.
"""

import json
import statistics
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np


def main():
    dz, du, width, depth, steps, batch, repeats = (int(a) for a in sys.argv[1:8])
    sizes = [2 * dz + 1 + du] + [width] * depth + [dz]
    key = jax.random.PRNGKey(0)
    params = []
    for a, b in zip(sizes[:-1], sizes[1:]):
        key, k1 = jax.random.split(key)
        params.append((jax.random.normal(k1, (a, b), jnp.float32) / np.sqrt(a), jnp.zeros((b,), jnp.float32)))

    def field(x):
        for i, (w, b) in enumerate(params):
            x = x @ w + b
            if i < len(params) - 1:
                x = jax.nn.silu(x)
        return x

    @jax.jit
    def score(y0, cond):
        h = 1.0 / steps

        def step(l, y):
            s = jnp.full((y.shape[0], 1), l * h, jnp.float32)
            return y + h * field(jnp.concatenate([y, s, cond], axis=1))

        y = jax.lax.fori_loop(0, steps, step, y0)
        return 0.5 * jnp.sum(y * y, axis=1)

    rng = np.random.default_rng(0)
    y0 = jnp.asarray(rng.normal(size=(batch, dz)).astype(np.float32))
    cond = jnp.asarray(rng.normal(size=(batch, dz + du)).astype(np.float32))
    score(y0, cond).block_until_ready()
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        score(y0, cond).block_until_ready()
        times.append(time.perf_counter() - t0)
    print(json.dumps({"seconds": statistics.median(times)}))


if __name__ == "__main__":
    main()
