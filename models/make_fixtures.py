"""Build the small ONNX bundles under models/fixtures/ that the Rust tests use.

    python models/make_fixtures.py [NAME ...]

(names build only those bundles, e.g. `action_rmsnorm`, leaving the others as committed)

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
          differences at the default step disagree with the right JVP by their
          h^2 term, which the extrapolation from h and 2h cancels (`obs.npz` only);
- rssm_sparse: the same with 8 groups of 16 classes and a peaked prior, so
          that most one-hot dimensions never change over its observations
          (`obs.npz` only: 120 episodes of 20 steps);
- action_rmsnorm: a small RSSM (Dz 16) whose GRU takes the control through
          a zero-bias Linear and RMSNorm, with controls often on an axis, so
          that one basis direction's tangent is tiny and its f32 finite
          differences are mostly round-off; its JVP graph is checked against
          jacfwd (its README.md gives the largest difference);
- action_rmsnorm_x3, action_rmsnorm_x1_05, action_rmsnorm_clipped: its
          dynamics with a wrong JVP graph (the tangent times 3, times 1.05,
          and the derivative of the dynamics with u clipped to [-1, 1]).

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


def rssm_functions(key, deter, groups, classes, obs_dim=OBS, du=DU, hidden=32, peak=0.0, unimix=UNIMIX, embed=None):
    """A DreamerV3-style RSSM with random weights: GRU core, categorical stochastic latent with unimix and a one-hot
    mode. Returns (observe, imagine, imagine_diff) as `export_recurrent_bundle` takes them.

    `peak` > 0 biases the logits of class c of every group by -peak * c / (classes - 1), so that the first classes
    win nearly always and the last almost never: a model in which most one-hot dimensions are constant over its
    observations, as in a trained DreamerV3 latent.

    `embed`, a pair (function of u, its output width), feeds the GRU the embedded control instead of u itself.
    """
    embed_u, embed_width = embed if embed is not None else (None, du)
    k = jax.random.split(key, 6)
    gin = groups * classes + embed_width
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
        if embed_u is not None:
            u = embed_u(u)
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

    recurrent_reference(out, observe, imagine, imagine_diff, observations(3), DETER, GROUPS, CLASSES)


def recurrent_reference(out, observe, imagine, imagine_diff, obs_set, deter, groups, classes):
    """Writes `obs.npz` and `reference.npz`: the posterior run step by step, state reset to zeros at each episode
    start (u_prev too), latents flattened deter first, and JAX's control Jacobians of (deter, probs) at them.
    Returns the reference rows (z, u) and those Jacobians."""
    obs, u_all, ep = obs_set["obs"], obs_set["u"], obs_set["episode"]
    n = len(ep)
    zs = np.zeros((n, deter + groups * classes), np.float32)
    d, s, up = np.zeros((1, deter), np.float32), np.zeros((1, groups, classes), np.float32), np.zeros((1, DU), np.float32)
    for i in range(n):
        if i == 0 or ep[i] != ep[i - 1]:
            d, s, up = d * 0, s * 0, up * 0
        d, s, _ = (np.asarray(x) for x in observe(jnp.asarray(d), jnp.asarray(s), jnp.asarray(up), jnp.asarray(obs[i:i + 1])))
        zs[i] = np.concatenate([d[0], s[0].reshape(-1)])
        up = u_all[i:i + 1]
    idx, _ = transition_rows(ep)
    z_t = zs[idx]
    dn, sn, _ = imagine(jnp.asarray(z_t[:, :deter]), jnp.asarray(z_t[:, deter:].reshape(-1, groups, classes)),
                        jnp.asarray(u_all[idx]))
    z_pred = np.concatenate([np.asarray(dn), np.asarray(sn).reshape(len(idx), -1)], axis=1)

    def diff_flat(zz, uu):
        dd, pp = imagine_diff(zz[None, :deter], zz[None, deter:].reshape(1, groups, classes), uu[None])
        return jnp.concatenate([dd[0], pp[0].reshape(-1)])

    jac = np.asarray(jax.vmap(jax.jacfwd(diff_flat, argnums=1))(jnp.asarray(z_t), jnp.asarray(u_all[idx])))
    np.savez(os.path.join(out, "obs.npz"), **obs_set)
    np.savez(os.path.join(out, "reference.npz"), z=z_t, u=u_all[idx], z_pred=z_pred, z_next=zs[idx + 1],
             episode=ep[idx], jac_norm2=(jac ** 2).sum(axis=(1, 2)).astype(np.float32))
    return z_t, u_all[idx], jac


def curved():
    """z' = A z + RMSNorm(W u) B: DreamerV3's action embedding (a Linear, then RMSNorm), sharply curved near u = 0.

    With eps 3e-3 and controls within +-0.02, central differences at `--check-jvp`'s default step (2e-3) disagree
    with the exact JVP beyond the default tolerance 1e-3 on about half of the samples (up to 1.4e-3), and agree
    within 4e-4 at half that step (in float64): an h^2 term, which the check's extrapolation from h and 2h cancels.
    At 4x the step the differences at h, 2h and 4h no longer shrink as h^2, and the check calls most samples
    inconclusive.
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


ACTION_BOUND, ACTION_EPS, ACTION_WIDTH = 1.5, 1e-4, 8


def action_rmsnorm_functions():
    """A small RSSM (deter 8, 2 x 4 classes: Dz 16) whose GRU takes the control through DreamerV3's action
    embedding, a zero-bias Linear and then RMSNorm (eps 1e-4). RMSNorm is all but scale-invariant, so J_u F is all
    but zero along u itself: a control on an axis has a basis direction whose tangent is about 1e-4 of the other."""
    k_embed, k_rssm = jax.random.split(jax.random.PRNGKey(11))
    w = jax.random.normal(k_embed, (DU, ACTION_WIDTH), jnp.float32) / np.sqrt(DU)

    def embed(u):
        x = u @ w
        return x / jnp.sqrt(jnp.mean(x * x, axis=-1, keepdims=True) + ACTION_EPS)

    return rssm_functions(k_rssm, 8, 2, 4, embed=(embed, ACTION_WIDTH))


def action_observations():
    """24 episodes of 15 steps with controls in +-1.5, a third of them moving u_0 alone and a third u_1 alone (the
    other control at 0): steering only, or throttle only."""
    obs_set = observations(9, episodes=24, steps=15)
    rng = np.random.default_rng(9)
    n = len(obs_set["episode"])
    u = rng.uniform(-ACTION_BOUND, ACTION_BOUND, size=(n, DU)).astype(np.float32)
    alone = rng.integers(0, 3, size=n)
    u[alone == 1, 1] = 0.0
    u[alone == 2, 0] = 0.0
    obs_set["u"] = u
    return obs_set


def _recurrent_graph_names():
    return (["deter", "stoch", "u", "v"], ["deter_next", "stoch_probs_next", "jvp_deter", "jvp_stoch_probs"])


def _jvp_against_jacfwd(out, z, u, jac, deter, groups, classes):
    """The largest |J v - jacfwd| over the reference rows and the control basis, the JVP graph run in ONNX Runtime."""
    import onnxruntime as ort

    session = ort.InferenceSession(os.path.join(out, "jvp.onnx"), providers=["CPUExecutionProvider"])
    names, outputs = _recurrent_graph_names()
    worst = 0.0
    for j in range(DU):
        v = np.zeros_like(u)
        v[:, j] = 1.0
        feed = dict(zip(names, [z[:, :deter], z[:, deter:].reshape(-1, groups, classes), u, v]))
        _, _, td, tp = session.run(outputs, feed)
        t = np.concatenate([td, tp.reshape(len(u), -1)], axis=1)
        worst = max(worst, float(np.max(np.abs(t - jac[:, :, j]))))
    return worst


def action_rmsnorm():
    """`action_rmsnorm`, with its JVP graph checked against jacfwd, and three bundles with the same dynamics and a
    wrong JVP graph: the tangent times 3 (`action_rmsnorm_x3`), times 1.05 (`action_rmsnorm_x1_05`), and the
    derivative of the dynamics with the control clipped to [-1, 1] (`action_rmsnorm_clipped`: right within |u| <= 1,
    zero along a clipped axis and taken at the clipped control outside), each with the right primal outputs."""
    from oodtool_export import _jvp_of_two, _save

    deter, groups, classes = 8, 2, 4
    observe, imagine, imagine_diff = action_rmsnorm_functions()
    out = os.path.join(OUT, "action_rmsnorm")
    export_recurrent_bundle(out, observe=observe, imagine=imagine, imagine_diff=imagine_diff, obs_shape=(OBS,),
                            deter=deter, stoch=(groups, classes), du=DU, u_low=[-ACTION_BOUND] * DU,
                            u_high=[ACTION_BOUND] * DU)
    z, u, jac = recurrent_reference(out, observe, imagine, imagine_diff, action_observations(), deter, groups,
                                    classes)
    worst = _jvp_against_jacfwd(out, z, u, jac, deter, groups, classes)
    assert worst < 1e-5, f"action_rmsnorm: the JVP graph differs from jacfwd by {worst:.3g}"
    small = np.sort(np.linalg.norm(jac, axis=1).min(axis=1))
    with open(os.path.join(out, "README.md"), "w") as f:
        f.write(
            "# action_rmsnorm\n\n"
            "Written by `models/make_fixtures.py action_rmsnorm` (`action_rmsnorm_functions` there): an RSSM whose GRU\n"
            "takes the control through a zero-bias Linear and RMSNorm (eps 1e-4), with controls in +-1.5, a third of\n"
            "them on each axis. On the reference rows (`reference.npz`) its JVP graph, run in ONNX Runtime, differs\n"
            f"from JAX's `jacfwd` by at most {worst:.1e} (absolute, over the {len(u)} rows and both basis directions).\n"
            f"The smaller of the two tangents ||J_u F e_j|| is below 1e-3 on {int((small < 1e-3).sum())} rows\n"
            f"(smallest {small[0]:.1e}); the larger is {np.linalg.norm(jac, axis=1).max(axis=1).min():.2f} or more.\n")

    right = _jvp_of_two(imagine_diff)
    clipped = _jvp_of_two(lambda d, s, uu: imagine_diff(d, s, jnp.clip(uu, -1.0, 1.0)))

    def scaled(k):
        def jvp(d, s, uu, v):
            a, b, ta, tb = right(d, s, uu, v)
            return a, b, k * ta, k * tb

        return jvp

    def clipped_jvp(d, s, uu, v):
        a, b = imagine_diff(d, s, uu)
        _, _, ta, tb = clipped(d, s, uu, v)
        return a, b, ta, tb

    names, outputs = _recurrent_graph_names()
    specs = [("B", deter), ("B", groups, classes), ("B", DU), ("B", DU)]
    for name, fn in (("action_rmsnorm_x3", scaled(3.0)), ("action_rmsnorm_x1_05", scaled(1.05)),
                     ("action_rmsnorm_clipped", clipped_jvp)):
        variant = os.path.join(OUT, name)
        os.makedirs(variant, exist_ok=True)
        for f in ("observe.onnx", "imagine.onnx", "obs.npz"):
            shutil.copy(os.path.join(out, f), os.path.join(variant, f))
        with open(os.path.join(out, "bundle.json")) as f:
            manifest = json.load(f)
        manifest["name"] = name
        with open(os.path.join(variant, "bundle.json"), "w") as f:
            json.dump(manifest, f, indent=2)
            f.write("\n")
        _save(fn, specs, names, outputs, os.path.join(variant, "jvp.onnx"))


BUILDERS = {
    "linear": linear, "noisy": noisy, "mlp": mlp, "lying": lying, "impostor": impostor, "mirrored": mirrored,
    "fixed_batch": fixed_batch, "rssm": rssm, "rssm_sparse": rssm_sparse, "curved": curved,
    "action_rmsnorm": action_rmsnorm,
}


if __name__ == "__main__":
    import sys

    # Names build only those bundles, so that adding one leaves the committed others untouched.
    unknown = [a for a in sys.argv[1:] if a not in BUILDERS]
    if unknown:
        sys.exit(f"unknown fixture(s) {unknown}; known: {', '.join(BUILDERS)}")
    for name in sys.argv[1:] or BUILDERS:
        BUILDERS[name]()
    print("wrote", ", ".join(sorted(os.listdir(OUT))), "under", OUT)
