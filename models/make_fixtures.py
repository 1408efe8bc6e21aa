"""Build the small ONNX bundles under models/fixtures/ that the Rust tests use.

    python models/make_fixtures.py

- linear: z = W obs, z' = A z + B u, so ||J_u F||_F^2 = ||B||_F^2 exactly;
- noisy:  the linear model as a Gaussian prior with std 0.1 (1 + |u_0|);
- mlp:    tanh MLP encoder and residual tanh MLP dynamics, with a JVP graph;
- lying:  the mlp graphs under a manifest that declares a wrong latent size;
- impostor: the linear bundle with the JVP graph of another linear model
          (the same inputs and outputs), which `--check-jvp` must catch;
- mirrored: the linear bundle with a JVP graph whose primal is right and
          whose tangent is -J v (the right norms, the wrong directions);
- fixed_batch: the linear bundle with an encoder whose batch dimension is
          fixed at 3, which loads but cannot run on other batch sizes;
- fixed_batch_dynamics: the same with the dynamics' batch fixed instead;
- rssm:   a small DreamerV3-style recurrent model: GRU core, categorical
          stochastic latent with unimix and a one-hot mode, deter and stoch as
          separate tensors, with observe, imagine and JVP graphs;
- curved: z' = A z + RMSNorm(W u) B, DreamerV3's Linear-then-RMSNorm action
          embedding, sharply curved near u = 0, with controls near 0: finite
          differences at the default step disagree with the right JVP, and
          agree at half the step (`obs.npz` only);
- rssm_sparse: the same with 8 groups of 16 classes and a peaked prior, so
          that most one-hot dimensions never change over its observations
          (`obs.npz` only: 120 episodes of 20 steps).

Each bundle gets `reference.npz`: an observation set (obs, u, episode, and a
pass-through `group`) and the latents, predictions and control Jacobians JAX
computes for it, so the Rust side can check its encode against JAX.
Parameters come from fixed seeds: rerunning gives the same models.
"""

import json
import logging
import os
import shutil

import jax
import jax.numpy as jnp
import numpy as np

from fixture_data import DU, OBS, observations, transition_rows
from oodtool_export import export_markov_bundle, export_recurrent_bundle

# onnx_ir warns about untyped shape constants it skips; the graphs are complete.
logging.getLogger("onnx_ir").setLevel(logging.ERROR)

HERE = os.path.dirname(os.path.abspath(__file__))
OUT = os.path.join(HERE, "fixtures")


def dense(key, n_in, n_out, scale=1.0):
    kw, kb = jax.random.split(key)
    w = jax.random.normal(kw, (n_in, n_out), jnp.float32) * scale / np.sqrt(n_in)
    b = jax.random.normal(kb, (n_out,), jnp.float32) * 0.1
    return w, b


def reference(out_dir, encoder, dynamics, obs_set):
    z = np.asarray(encoder(jnp.asarray(obs_set["obs"])))
    ep = obs_set["episode"]
    idx, t = transition_rows(ep)
    u = obs_set["u"][idx]
    z_t = z[idx]
    z_pred = np.asarray(dynamics(jnp.asarray(z_t), jnp.asarray(u)))
    jac = np.asarray(jax.vmap(jax.jacfwd(lambda zz, uu: dynamics(zz[None], uu[None])[0], argnums=1))(z_t, u))
    np.savez(os.path.join(out_dir, "obs.npz"), **obs_set)
    np.savez(
        os.path.join(out_dir, "reference.npz"),
        z=z_t, u=u, z_pred=z_pred, z_next=z[idx + 1], episode=ep[idx],
        t=t,
        jac_norm2=(jac ** 2).sum(axis=(1, 2)).astype(np.float32),
    )


def linear_model():
    """z = W obs, z' = A z + B u, from fixed seeds; returns (enc, dyn, B, dz)."""
    k = jax.random.split(jax.random.PRNGKey(0), 3)
    dz = 4
    w = jax.random.normal(k[0], (OBS, dz), jnp.float32) * 0.5
    a = jax.random.normal(k[1], (dz, dz), jnp.float32) * 0.3
    b = jax.random.normal(k[2], (DU, dz), jnp.float32)

    def enc(obs):
        return obs @ w

    def dyn(z, u):
        return z @ a + u @ b

    return enc, dyn, b, dz


def linear():
    enc, dyn, b, dz = linear_model()
    out = os.path.join(OUT, "linear")
    export_markov_bundle(out, encoder=enc, dynamics=dyn, obs_shape=(OBS,), dz=dz, du=DU, u_low=[-1, -1], u_high=[1, 1])
    reference(out, enc, dyn, observations(1))
    np.savez(os.path.join(out, "b_frobenius.npz"), b_norm2=np.float32((np.asarray(b) ** 2).sum()))


def noisy():
    enc, dyn, _, dz = linear_model()

    def std(z, u):
        return 0.1 * (1.0 + jnp.abs(u[:, :1])) * jnp.ones_like(z)

    out = os.path.join(OUT, "noisy")
    export_markov_bundle(out, encoder=enc, dynamics=dyn, obs_shape=(OBS,), dz=dz, du=DU, u_low=[-1, -1], u_high=[1, 1],
                         prior_std=std)
    np.savez(os.path.join(out, "obs.npz"), **observations(4))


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


def _linear_with(name, graph, fn, inputs, input_names, output_names):
    """The linear bundle's files with `fn` as its `graph`."""
    import tempfile

    from oodtool_export import _save

    src, out = os.path.join(OUT, "linear"), os.path.join(OUT, name)
    os.makedirs(out, exist_ok=True)
    for f in ("encoder.onnx", "dynamics.onnx", "jvp.onnx", "obs.npz"):
        if f != graph:
            shutil.copy(os.path.join(src, f), os.path.join(out, f))
    with open(os.path.join(src, "bundle.json")) as f:
        manifest = json.load(f)
    manifest["name"] = name
    with open(os.path.join(out, "bundle.json"), "w") as f:
        json.dump(manifest, f, indent=2)
        f.write("\n")
    with tempfile.TemporaryDirectory() as tmp:
        path = os.path.join(tmp, graph)
        _save(fn, inputs, input_names, output_names, path)
        shutil.copy(path, os.path.join(out, graph))


def _linear_with_jvp(name, jvp_fn):
    """The linear bundle's files with `jvp_fn` as its JVP graph."""
    dz = linear_model()[3]
    _linear_with(name, "jvp.onnx", jvp_fn, [("B", dz), ("B", DU), ("B", DU)], ["z", "u", "v"], ["z_pred", "jvp"])


def impostor():
    from oodtool_export import jvp_of

    k = jax.random.split(jax.random.PRNGKey(7), 2)
    _, dyn, _, dz = linear_model()
    a = jax.random.normal(k[0], (dz, dz), jnp.float32) * 0.3
    b = jax.random.normal(k[1], (DU, dz), jnp.float32)
    _linear_with_jvp("impostor", jvp_of(lambda z, u: z @ a + u @ b))


def mirrored():
    from oodtool_export import jvp_of

    _, dyn, _, _ = linear_model()
    right = jvp_of(dyn)

    def wrong(z, u, v):
        p, t = right(z, u, v)
        return p, -t

    _linear_with_jvp("mirrored", wrong)


def fixed_batch():
    """The linear bundle with one graph's batch dimension fixed at 3: the encoder (`fixed_batch`) or the dynamics
    (`fixed_batch_dynamics`, which fails only after the encoder has run)."""
    enc, dyn, _, dz = linear_model()
    _linear_with("fixed_batch", "encoder.onnx", enc, [(3, OBS)], ["obs"], ["z"])
    _linear_with("fixed_batch_dynamics", "dynamics.onnx", dyn, [(3, dz), (3, DU)], ["z", "u"], ["z_pred"])


DETER, GROUPS, CLASSES, UNIMIX = 16, 4, 4, 0.01


def rssm_functions(key, deter, groups, classes, obs_dim=OBS, du=DU, hidden=32, peak=0.0, unimix=UNIMIX):
    """A DreamerV3-style RSSM with random weights: GRU core, categorical stochastic latent with unimix and a one-hot
    mode. Returns (observe, imagine, imagine_diff) as `export_recurrent_bundle` takes them.

    `peak` > 0 biases the logits of class c of every group by -peak * c / (classes - 1), so that the first classes
    win nearly always and the last almost never: a model in which most one-hot dimensions are constant over its
    observations, as in a trained DreamerV3 latent.
    """
    k = jax.random.split(key, 6)
    gin = groups * classes + du
    gru_x = dense(k[0], gin, 3 * deter)
    gru_h = dense(k[1], deter, 3 * deter)
    post1, post2 = dense(k[2], deter + obs_dim, hidden), dense(k[3], hidden, groups * classes, 3.0)
    prior1, prior2 = dense(k[4], deter, hidden), dense(k[5], hidden, groups * classes, 3.0)
    bias = jnp.tile(-peak * jnp.arange(classes, dtype=jnp.float32) / max(classes - 1, 1), groups)

    def gru(h, x):
        gx = x @ gru_x[0] + gru_x[1]
        gh = h @ gru_h[0] + gru_h[1]
        r = jax.nn.sigmoid(gx[:, :deter] + gh[:, :deter])
        zt = jax.nn.sigmoid(gx[:, deter:2 * deter] + gh[:, deter:2 * deter])
        n = jnp.tanh(gx[:, 2 * deter:] + r * gh[:, 2 * deter:])
        return (1.0 - zt) * n + zt * h

    def probs(logits):
        if peak > 0:
            logits = logits + bias
        p = jax.nn.softmax(logits.reshape(-1, groups, classes), axis=-1)
        return (1.0 - unimix) * p + unimix / classes

    def mode(p):
        # jax2onnx has no JVP rule for argmax; the mode is only exported
        # forward, and the JVP graph is taken on the probabilities.
        return jax.nn.one_hot(jnp.argmax(p, axis=-1), classes, dtype=jnp.float32)

    def step(d, stoch, u):
        return gru(d, jnp.concatenate([stoch.reshape(-1, groups * classes), u], axis=-1))

    def prior(d):
        return probs(jnp.tanh(d @ prior1[0] + prior1[1]) @ prior2[0] + prior2[1])

    def observe(deter_prev, stoch_prev, u_prev, obs):
        d = step(deter_prev, stoch_prev, u_prev)
        p = probs(jnp.tanh(jnp.concatenate([d, obs], axis=-1) @ post1[0] + post1[1]) @ post2[0] + post2[1])
        return d, mode(p), p

    def imagine(d, stoch, u):
        d = step(d, stoch, u)
        p = prior(d)
        return d, mode(p), p

    def imagine_diff(d, stoch, u):
        d = step(d, stoch, u)
        return d, prior(d)

    return observe, imagine, imagine_diff


def rssm():
    observe, imagine, imagine_diff = rssm_functions(jax.random.PRNGKey(2), DETER, GROUPS, CLASSES)

    out = os.path.join(OUT, "rssm")
    export_recurrent_bundle(out, observe=observe, imagine=imagine, imagine_diff=imagine_diff, obs_shape=(OBS,),
                            deter=DETER, stoch=(GROUPS, CLASSES), du=DU, u_low=[-1, -1], u_high=[1, 1])

    # Reference: the posterior run step by step, state reset to zeros at each
    # episode start (u_prev too), latents flattened deter first.
    obs_set = observations(3)
    obs, u_all, ep = obs_set["obs"], obs_set["u"], obs_set["episode"]
    n = len(ep)
    zs = np.zeros((n, DETER + GROUPS * CLASSES), np.float32)
    d, s, up = np.zeros((1, DETER), np.float32), np.zeros((1, GROUPS, CLASSES), np.float32), np.zeros((1, DU), np.float32)
    for i in range(n):
        if i == 0 or ep[i] != ep[i - 1]:
            d, s, up = d * 0, s * 0, up * 0
        d, s, _ = (np.asarray(x) for x in observe(jnp.asarray(d), jnp.asarray(s), jnp.asarray(up), jnp.asarray(obs[i:i + 1])))
        zs[i] = np.concatenate([d[0], s[0].reshape(-1)])
        up = u_all[i:i + 1]
    idx, _ = transition_rows(ep)
    z_t = zs[idx]
    dn, sn, _ = imagine(jnp.asarray(z_t[:, :DETER]), jnp.asarray(z_t[:, DETER:].reshape(-1, GROUPS, CLASSES)),
                        jnp.asarray(u_all[idx]))
    z_pred = np.concatenate([np.asarray(dn), np.asarray(sn).reshape(len(idx), -1)], axis=1)

    def diff_flat(zz, uu):
        dd, pp = imagine_diff(zz[None, :DETER], zz[None, DETER:].reshape(1, GROUPS, CLASSES), uu[None])
        return jnp.concatenate([dd[0], pp[0].reshape(-1)])

    jac = np.asarray(jax.vmap(jax.jacfwd(diff_flat, argnums=1))(jnp.asarray(z_t), jnp.asarray(u_all[idx])))
    np.savez(os.path.join(out, "obs.npz"), **obs_set)
    np.savez(os.path.join(out, "reference.npz"), z=z_t, u=u_all[idx], z_pred=z_pred, z_next=zs[idx + 1],
             episode=ep[idx], jac_norm2=(jac ** 2).sum(axis=(1, 2)).astype(np.float32))


def curved():
    """z' = A z + RMSNorm(W u) B: DreamerV3's action embedding (a Linear, then RMSNorm), sharply curved near u = 0.

    With eps 3e-3 and controls within +-0.02, central differences at `--check-jvp`'s default step (2e-3) disagree
    with the exact JVP beyond the default tolerance 1e-3 on about half of the samples (up to 1.4e-3), and agree
    within 4e-4 at half that step (in float64): false alarms that the step halving clears. At 4x the step, the disagreement holds
    at half of it too.
    """
    k = jax.random.split(jax.random.PRNGKey(7), 4)
    dz, width, eps = 4, 4, 3e-3
    w = jax.random.normal(k[0], (OBS, dz), jnp.float32) * 0.5
    a = jax.random.normal(k[1], (dz, dz), jnp.float32) * 0.3
    emb = jax.random.normal(k[2], (DU, width), jnp.float32)
    b = jax.random.normal(k[3], (width, dz), jnp.float32) * 0.5

    def enc(obs):
        return obs @ w

    def dyn(z, u):
        x = u @ emb
        return z @ a + (x / jnp.sqrt(jnp.mean(x * x, axis=-1, keepdims=True) + eps)) @ b

    out = os.path.join(OUT, "curved")
    export_markov_bundle(out, encoder=enc, dynamics=dyn, obs_shape=(OBS,), dz=dz, du=DU, u_low=[-1, -1], u_high=[1, 1])
    obs_set = observations(8)
    obs_set["u"] = (obs_set["u"] * 0.02).astype(np.float32)
    np.savez(os.path.join(out, "obs.npz"), **obs_set)


def rssm_sparse():
    """8 groups of 16 classes under a peaked prior: most classes are never active in its observations."""
    groups, classes = 8, 16
    observe, imagine, imagine_diff = rssm_functions(jax.random.PRNGKey(5), DETER, groups, classes, peak=6.0)
    out = os.path.join(OUT, "rssm_sparse")
    export_recurrent_bundle(out, observe=observe, imagine=imagine, imagine_diff=imagine_diff, obs_shape=(OBS,),
                            deter=DETER, stoch=(groups, classes), du=DU, u_low=[-1, -1], u_high=[1, 1])
    np.savez(os.path.join(out, "obs.npz"), **observations(6, episodes=120, steps=20))


if __name__ == "__main__":
    linear()
    noisy()
    mlp()
    lying()
    impostor()
    mirrored()
    fixed_batch()
    rssm()
    rssm_sparse()
    curved()
    print("wrote", ", ".join(sorted(os.listdir(OUT))), "under", OUT)
