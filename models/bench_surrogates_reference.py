"""JAX reference for `cargo bench -p oodtool-tests --bench surrogates`: the
same networks as the fm and ensemble plugins, written plainly in JAX and
jitted, on the CPU. Every command prints one JSON line with median seconds.

    python models/bench_surrogates_reference.py fm-score DZ DU WIDTH DEPTH STEPS BATCH REPEATS
    python models/bench_surrogates_reference.py ensemble-score DZ DU WIDTH DEPTH MEMBERS BATCH REPEATS
    python models/bench_surrogates_reference.py fm-train DZ DU WIDTH DEPTH N EPOCHS BATCH
    python models/bench_surrogates_reference.py ensemble-train DZ DU WIDTH DEPTH MEMBERS N EPOCHS BATCH
    python models/bench_surrogates_reference.py fm-heldout FILE SEED WIDTH DEPTH EPOCHS BATCH
    python models/bench_surrogates_reference.py ensemble-heldout FILE SEED WIDTH DEPTH MEMBERS EPOCHS BATCH

Scoring: median over REPEATS calls after a warm-up call (compilation is not
timed). Training: AdamW (lr 1e-3, no weight decay) over N samples for EPOCHS
epochs of minibatches of BATCH; `seconds` excludes the first epoch, which
compiles, and is scaled to EPOCHS epochs; `compile_seconds` is that first
epoch's time.

Held-out loss (`*-heldout`): the same training on the training rows of FILE
(an .npz the bench writes: z, u, z_pred, and held-out rows hz, hu, hz_pred
with flow times s and noise eps), standardized by the training rows' mean
and standard deviation as the plugins do, then the loss training minimises
on the held-out rows: `loss`, the flow-matching squared error per value
(with FILE's s and eps), or the members' mean Gaussian NLL per value.
"""

import json
import statistics
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np
import optax


def init_mlp(key, sizes):
    params = []
    for a, b in zip(sizes[:-1], sizes[1:]):
        key, k1, k2 = jax.random.split(key, 3)
        bound = 1.0 / np.sqrt(a)
        params.append((jax.random.uniform(k1, (a, b), jnp.float32, -bound, bound),
                       jax.random.uniform(k2, (b,), jnp.float32, -bound, bound)))
    return params


def mlp(params, x):
    for i, (w, b) in enumerate(params):
        x = x @ w + b
        if i < len(params) - 1:
            x = jax.nn.silu(x)
    return x


def soft_floor(raw, floor=-8.0):
    return floor + jax.nn.softplus(raw - floor)


def jrd(mean, log_var):
    """Order-2 Jensen-Renyi divergence of M diagonal Gaussians, [B, M, D] -> [B]."""
    m = mean.shape[1]
    var = jnp.exp(log_var)
    s = var[:, :, None, :] + var[:, None, :, :]
    diff = mean[:, :, None, :] - mean[:, None, :, :]
    terms = -0.5 * jnp.sum(jnp.log(s) + diff * diff / s, axis=-1)
    mixture = -(jax.scipy.special.logsumexp(terms.reshape(terms.shape[0], -1), axis=1) - 2.0 * jnp.log(m))
    members = jnp.mean(jnp.sum(0.5 * (jnp.log(2.0) + log_var), axis=-1), axis=1)
    return mixture - members


def median_time(fn, args, repeats):
    jax.block_until_ready(fn(*args))
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(fn(*args))
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def fm_score(dz, du, width, depth, steps, batch, repeats):
    params = init_mlp(jax.random.PRNGKey(0), [2 * dz + 1 + du] + [width] * depth + [dz])

    @jax.jit
    def score(y0, cond):
        h = 1.0 / steps

        def step(l, y):
            s = jnp.full((y.shape[0], 1), l * h, jnp.float32)
            return y + h * mlp(params, jnp.concatenate([y, s, cond], axis=1))

        y = jax.lax.fori_loop(0, steps, step, y0)
        return 0.5 * jnp.sum(y * y, axis=1)

    rng = np.random.default_rng(0)
    y0 = jnp.asarray(rng.normal(size=(batch, dz)).astype(np.float32))
    cond = jnp.asarray(rng.normal(size=(batch, dz + du)).astype(np.float32))
    return {"seconds": median_time(score, (y0, cond), repeats)}


def ensemble_params(dz, du, width, depth, members, seed=0):
    keys = jax.random.split(jax.random.PRNGKey(seed), members)
    return jax.vmap(lambda k: init_mlp(k, [dz + du] + [width] * depth + [2 * dz]))(keys)


def ensemble_score(dz, du, width, depth, members, batch, repeats):
    params = ensemble_params(dz, du, width, depth, members)

    @jax.jit
    def score(x):
        out = jax.vmap(lambda p: mlp(p, x))(params)  # [M, B, 2 dz]
        out = jnp.transpose(out, (1, 0, 2))
        return jrd(out[..., :dz], soft_floor(out[..., dz:]))

    x = jnp.asarray(np.random.default_rng(0).normal(size=(batch, dz + du)).astype(np.float32))
    return {"seconds": median_time(score, (x,), repeats)}


def train_loop(loss, params, n, epochs, batch, make_batch, seed=1):
    opt = optax.adamw(1e-3, weight_decay=0.0)
    state = opt.init(params)

    @jax.jit
    def update(params, state, key, idx):
        g = jax.grad(loss)(params, *make_batch(key, idx))
        upd, state = opt.update(g, state, params)
        return optax.apply_updates(params, upd), state

    key = jax.random.PRNGKey(seed)
    rng = np.random.default_rng(seed)
    epoch_times = []
    for _ in range(epochs):
        t0 = time.perf_counter()
        order = rng.permutation(n)
        # Full batches only, so one compiled shape serves every step.
        for start in range(0, n - batch + 1, batch):
            key, k = jax.random.split(key)
            params, state = update(params, state, k, jnp.asarray(order[start:start + batch]))
        jax.block_until_ready(params)
        epoch_times.append(time.perf_counter() - t0)
    steady = statistics.median(epoch_times[1:]) if epochs > 1 else epoch_times[0]
    return {"seconds": steady * epochs, "compile_seconds": epoch_times[0]}, params


def fm_make_batch(y, c, dz):
    def make_batch(key, idx):
        ks, ke = jax.random.split(key)
        s = jax.random.uniform(ks, (idx.shape[0], 1))
        eps = jax.random.normal(ke, (idx.shape[0], dz))
        yb = y[idx]
        return jnp.concatenate([(1 - s) * yb + s * eps, s, c[idx]], axis=1), eps - yb
    return make_batch


def fm_loss(p, x, t):
    return jnp.mean((mlp(p, x) - t) ** 2)


def fm_train(dz, du, width, depth, n, epochs, batch):
    rng = np.random.default_rng(0)
    y = jnp.asarray(rng.normal(size=(n, dz)).astype(np.float32))
    c = jnp.asarray(rng.normal(size=(n, dz + du)).astype(np.float32))
    params = init_mlp(jax.random.PRNGKey(0), [2 * dz + 1 + du] + [width] * depth + [dz])
    return train_loop(fm_loss, params, n, epochs, batch, fm_make_batch(y, c, dz))[0]


def standardized(path):
    """FILE's training and held-out (z, u) and z_pred, standardized by the
    training rows (population standard deviation, in f64, as the plugins)."""
    f = np.load(path)

    def std(train, held):
        train, held = train.astype(np.float64), held.astype(np.float64)
        m, s = train.mean(axis=0), train.std(axis=0)
        return [jnp.asarray(((a - m) / s).astype(np.float32)) for a in (train, held)]

    c, hc = std(np.concatenate([f["z"], f["u"]], axis=1), np.concatenate([f["hz"], f["hu"]], axis=1))
    y, hy = std(f["z_pred"], f["hz_pred"])
    return c, y, hc, hy, jnp.asarray(f["s"])[:, None], jnp.asarray(f["eps"])


def fm_heldout(path, seed, width, depth, epochs, batch):
    c, y, hc, hy, s, eps = standardized(path)
    n, dz = y.shape
    params = init_mlp(jax.random.PRNGKey(seed), [dz + 1 + c.shape[1]] + [width] * depth + [dz])
    _, params = train_loop(fm_loss, params, n, epochs, batch, fm_make_batch(y, c, dz), seed + 1)
    x = jnp.concatenate([(1 - s) * hy + s * eps, s, hc], axis=1)
    return {"loss": float(fm_loss(params, x, eps - hy))}


def member_nll(dz):
    def nll(p, xb, yb):
        out = mlp(p, xb)
        mean, lv = out[:, :dz], soft_floor(out[:, dz:])
        return 0.5 * jnp.mean(lv + (yb - mean) ** 2 * jnp.exp(-lv))
    return nll


def ensemble_fit(params, x, y, members, epochs, batch, seed):
    n, dz = y.shape
    boot = jnp.asarray(np.random.default_rng(seed).integers(0, n, size=(members, n)))

    def make_batch(key, idx):
        rows = boot[:, idx]  # each member's own bootstrap rows
        return x[rows], y[rows]

    def loss(p, xb, yb):
        return jnp.sum(jax.vmap(member_nll(dz))(p, xb, yb))

    return train_loop(loss, params, n, epochs, batch, make_batch, seed + 1)


def ensemble_train(dz, du, width, depth, members, n, epochs, batch):
    rng = np.random.default_rng(0)
    x = jnp.asarray(rng.normal(size=(n, dz + du)).astype(np.float32))
    y = jnp.asarray(rng.normal(size=(n, dz)).astype(np.float32))
    params = ensemble_params(dz, du, width, depth, members)
    return ensemble_fit(params, x, y, members, epochs, batch, 0)[0]


def ensemble_heldout(path, seed, width, depth, members, epochs, batch):
    c, y, hc, hy, _, _ = standardized(path)
    dz = y.shape[1]
    params = ensemble_params(dz, c.shape[1] - dz, width, depth, members, seed)
    _, params = ensemble_fit(params, c, y, members, epochs, batch, seed)
    nll = jax.vmap(member_nll(dz), in_axes=(0, None, None))(params, hc, hy)
    return {"loss": float(jnp.mean(nll))}


COMMANDS = {"fm-score": fm_score, "ensemble-score": ensemble_score, "fm-train": fm_train,
            "ensemble-train": ensemble_train, "fm-heldout": fm_heldout, "ensemble-heldout": ensemble_heldout}


def main():
    cmd, args = sys.argv[1], sys.argv[2:]
    if cmd.endswith("-heldout"):
        print(json.dumps(COMMANDS[cmd](args[0], *[int(a) for a in args[1:]])))
    else:
        print(json.dumps(COMMANDS[cmd](*[int(a) for a in args])))


if __name__ == "__main__":
    main()
