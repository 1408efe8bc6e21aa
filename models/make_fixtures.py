"""Build the small ONNX bundles under models/fixtures/ that the Rust tests use.

    python models/make_fixtures.py

- linear: z = W obs, z' = A z + B u, so ||J_u F||_F^2 = ||B||_F^2 exactly;
- mlp:    tanh MLP encoder and residual tanh MLP dynamics, with a JVP graph;
- lying:  the mlp graphs under a manifest that declares a wrong latent size.

Each bundle gets `reference.npz`: an observation set (obs, u, episode, and a
pass-through `group`) and the latents, predictions and control Jacobians JAX
computes for it, so the Rust side can check its encode against JAX.
Parameters come from fixed seeds: rerunning gives the same models.
"""

import json
import os
import shutil

import jax
import jax.numpy as jnp
import numpy as np

from oodtool_export import export_markov_bundle

HERE = os.path.dirname(os.path.abspath(__file__))
OUT = os.path.join(HERE, "fixtures")
OBS, DU = 6, 2


def dense(key, n_in, n_out, scale=1.0):
    kw, kb = jax.random.split(key)
    w = jax.random.normal(kw, (n_in, n_out), jnp.float32) * scale / np.sqrt(n_in)
    b = jax.random.normal(kb, (n_out,), jnp.float32) * 0.1
    return w, b


def observations(seed, episodes=12, steps=15):
    rng = np.random.default_rng(seed)
    n = episodes * steps
    return {
        "obs": rng.normal(size=(n, OBS)).astype(np.float32),
        "u": rng.uniform(-1, 1, size=(n, DU)).astype(np.float32),
        "episode": np.repeat(np.arange(episodes, dtype=np.int64), steps),
        "group": (np.arange(n, dtype=np.int64) % 3),
    }


def reference(out_dir, encoder, dynamics, obs_set):
    z = np.asarray(encoder(jnp.asarray(obs_set["obs"])))
    ep = obs_set["episode"]
    keep = np.append(ep[1:] == ep[:-1], False)  # the last step of an episode has no successor
    idx = np.nonzero(keep)[0]
    u = obs_set["u"][idx]
    z_t = z[idx]
    z_pred = np.asarray(dynamics(jnp.asarray(z_t), jnp.asarray(u)))
    jac = np.asarray(jax.vmap(jax.jacfwd(lambda zz, uu: dynamics(zz[None], uu[None])[0], argnums=1))(z_t, u))
    np.savez(os.path.join(out_dir, "obs.npz"), **obs_set)
    np.savez(
        os.path.join(out_dir, "reference.npz"),
        z=z_t, u=u, z_pred=z_pred, z_next=z[idx + 1], episode=ep[idx],
        t=(idx - np.searchsorted(ep, ep[idx])).astype(np.int64),
        jac_norm2=(jac ** 2).sum(axis=(1, 2)).astype(np.float32),
    )


def linear():
    k = jax.random.split(jax.random.PRNGKey(0), 3)
    dz = 4
    w = jax.random.normal(k[0], (OBS, dz), jnp.float32) * 0.5
    a = jax.random.normal(k[1], (dz, dz), jnp.float32) * 0.3
    b = jax.random.normal(k[2], (DU, dz), jnp.float32)

    def enc(obs):
        return obs @ w

    def dyn(z, u):
        return z @ a + u @ b

    out = os.path.join(OUT, "linear")
    export_markov_bundle(out, encoder=enc, dynamics=dyn, obs_shape=(OBS,), dz=dz, du=DU, u_low=[-1, -1], u_high=[1, 1])
    reference(out, enc, dyn, observations(1))
    np.savez(os.path.join(out, "b_frobenius.npz"), b_norm2=np.float32((np.asarray(b) ** 2).sum()))


def mlp():
    k = jax.random.split(jax.random.PRNGKey(1), 5)
    dz, hidden = 8, 32
    e1, e2 = dense(k[0], OBS, hidden), dense(k[1], hidden, dz)
    d1, d2, d3 = dense(k[2], dz + DU, hidden, 1.5), dense(k[3], hidden, hidden, 1.5), dense(k[4], hidden, dz)

    def enc(obs):
        h = jnp.tanh(obs @ e1[0] + e1[1])
        return h @ e2[0] + e2[1]

    def dyn(z, u):
        x = jnp.concatenate([z, u], axis=-1)
        h = jnp.tanh(x @ d1[0] + d1[1])
        h = jnp.tanh(h @ d2[0] + d2[1])
        return z + h @ d3[0] + d3[1]

    out = os.path.join(OUT, "mlp")
    export_markov_bundle(out, encoder=enc, dynamics=dyn, obs_shape=(OBS,), dz=dz, du=DU, u_low=[-1, -1], u_high=[1, 1])
    reference(out, enc, dyn, observations(2))


def lying():
    src, out = os.path.join(OUT, "mlp"), os.path.join(OUT, "lying")
    os.makedirs(out, exist_ok=True)
    for f in ("encoder.onnx", "dynamics.onnx", "jvp.onnx"):
        shutil.copy(os.path.join(src, f), os.path.join(out, f))
    with open(os.path.join(src, "bundle.json")) as f:
        manifest = json.load(f)
    manifest["name"] = "lying"
    manifest["latent"][0]["shape"] = [9]  # the graphs produce 8
    with open(os.path.join(out, "bundle.json"), "w") as f:
        json.dump(manifest, f, indent=2)
        f.write("\n")


if __name__ == "__main__":
    linear()
    mlp()
    lying()
    print("wrote", ", ".join(sorted(os.listdir(OUT))), "under", OUT)
