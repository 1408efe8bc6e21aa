"""A recurrent Dubins world model: a deterministic state h and a Gaussian
stochastic state s, as DreamerV3's RSSM has them (the paper's model class).

- h_t = GRU(h_{t-1}, [s_{t-1}, u_{t-1} / U_MAX]), from h, s, u = 0 at an
  episode's first step (the bundle contract for recurrent encoders).
- prior p(s_t | h_t) and posterior q(s_t | h_t, e(o_t)), both Gaussian; the
  embedding e is model.Encoder's conv trunk and MLP (its mean head, `embed`
  wide), the decoder model.Decoder on (h_t, s_t).
- The bundle's latent is z_t = (h_t, mean of q); its dynamics (h_t, s_t, u_t)
  -> (h_{t+1}, mean of p(s_{t+1} | h_{t+1})).

Why a second model: in the Markov model the successor depends on the control
only through the next image, and 0.05 s of another steering rate barely
changes a 32 px image, so a successor that moves as far as a detector needs is
a wrong one, and E_z grows with the margin (README). Here h_{t+1} takes u_t
directly, and the prior and the posterior of s_{t+1} share it: the successor
can carry the control without mispredicting the image, and E_z (prior
against posterior) does not charge for it.

The objective is model.losses' per step (reconstruction, KL to N(0, I),
balanced dyn/rep KLs with free bits, lam * the hinge on the high-support
transitions), summed over the valid steps of whole episodes.
"""

import dataclasses

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np

import sensitivity_reg as sr
from model import U_MAX, Decoder, Encoder, Linear, ModelConfig, Norm, gauss_kl, image_stats


@dataclasses.dataclass(frozen=True)
class RssmConfig:
    deter: int = 32
    stoch: int = 16
    embed: int = 64
    depth: int = 8
    hidden: int = 128
    keypoints: int = 8
    dec_width: int = 16
    min_std: float = 0.01

    def parts(self):
        """model.ModelConfig for the embedding (its `dz` is the embedding's width) and for the decoder."""
        base = dict(depth=self.depth, hidden=self.hidden, keypoints=self.keypoints, dec_width=self.dec_width,
                    min_std=self.min_std)
        return ModelConfig(dz=self.embed, **base), ModelConfig(dz=self.deter + self.stoch, **base)


class Gru(nn.Module):
    """DreamerV3's GRU cell: one LayerNormed projection of [x, h], the update gate biased towards keeping h."""
    size: int

    @nn.compact
    def __call__(self, h, x):
        parts = Norm()(Linear(3 * self.size)(jnp.concatenate([x, h], -1)))
        reset, cand, update = (parts[:, i * self.size:(i + 1) * self.size] for i in range(3))
        cand = jnp.tanh(jax.nn.sigmoid(reset) * cand)
        update = jax.nn.sigmoid(update - 1.0)
        return update * cand + (1.0 - update) * h


class Gaussian(nn.Module):
    """x -> (mean, std) of a diagonal Gaussian over `size` dims; the std starts near softplus(-std_offset).
    `hidden` 0 makes both linear in x."""
    size: int
    hidden: int
    min_std: float
    std_offset: float

    @nn.compact
    def __call__(self, x):
        if self.hidden:
            x = nn.silu(Norm()(Linear(self.hidden)(x)))
        std = nn.softplus(Linear(self.size, name="std")(x) - self.std_offset) + self.min_std
        return Linear(self.size, name="mean")(x), std


class Rssm(nn.Module):
    cfg: RssmConfig

    def setup(self):
        c = self.cfg
        embed_cfg, dec_cfg = c.parts()
        self.embedder = Encoder(embed_cfg)
        self.decoder = Decoder(dec_cfg)
        self.inp = Linear(c.hidden)
        self.inp_norm = Norm()
        self.gru = Gru(c.deter)
        self.prior_head = Gaussian(c.stoch, c.hidden, c.min_std, std_offset=1.0)
        # The posterior is linear in (h, e): the embedding is the Markov encoder's trunk, so q(s | h, o) is that
        # encoder's head plus a term in h, with its std's start near 0.02 (the decoder must find the few-pixel car
        # before the KL makes s noise). Behind a hidden layer of its own, and with a prior std starting there too,
        # s collapsed onto the prior (mean image, no information) within 200-1800 steps on every seed tried but one.
        self.post_head = Gaussian(c.stoch, 0, c.min_std, std_offset=4.0)

    def embed(self, obs):
        return self.embedder(obs)[0]

    def core(self, h, s, u):
        x = nn.silu(self.inp_norm(self.inp(jnp.concatenate([s, u / U_MAX], -1))))
        return self.gru(h, x)

    def prior(self, h):
        return self.prior_head(h)

    def posterior(self, h, e):
        return self.post_head(jnp.concatenate([h, e], -1))

    def decode(self, h, s):
        return self.decoder(jnp.concatenate([h, s], -1))

    def imagine(self, h, s, u):
        """(h_t, s_t, u_t) -> (h_{t+1}, prior mean, prior std)."""
        h = self.core(h, s, u)
        mean, std = self.prior(h)
        return h, mean, std

    def observe(self, h, s, u, obs):
        """The posterior step: (h_{t-1}, s_{t-1}, u_{t-1}, o_t) -> (h_t, posterior mean, posterior std)."""
        h = self.core(h, s, u)
        mean, std = self.posterior(h, self.embed(obs))
        return h, mean, std

    def __call__(self, obs, u):  # for init: touches every submodule
        b = obs.shape[0]
        h, s = jnp.zeros((b, self.cfg.deter)), jnp.zeros((b, self.cfg.stoch))
        h, mean, _ = self.observe(h, s, u, obs)
        return self.decode(h, mean), self.imagine(h, mean, u)


def init_params(cfg, key, images):
    """Random parameters, the embedding's input standardisation and the decoder's background from `images`."""
    model = Rssm(cfg)
    params = model.init(key, jnp.zeros((1, 32, 32, 3), jnp.uint8), jnp.zeros((1, 1), jnp.float32))["params"]
    mean, scale = image_stats(images)
    params = jax.tree_util.tree_map(lambda a: a, params)
    params["embedder"]["input_mean"] = jnp.asarray(mean)
    params["embedder"]["input_scale"] = jnp.asarray(scale)
    params["decoder"]["background"] = jnp.asarray(mean - 0.5)
    return model, params


class Episodes:
    """A split's episodes as padded sequences: `frame` [E, T] (row of the npz, -1 past the end) and `trans` [E, T]
    (index of the transition t -> t+1 in data.Split's rows, -1 where the step has no successor)."""

    def __init__(self, split, length):
        ep = split.arrays["episode"]
        starts = np.flatnonzero(np.append(True, ep[1:] != ep[:-1]))
        ends = np.append(starts[1:], len(ep))
        if (ends - starts).max() > length:
            raise ValueError(f"an episode has {(ends - starts).max()} steps, more than the sequence length {length}")
        self.frame = np.full((len(starts), length), -1, np.int64)
        self.trans = np.full((len(starts), length), -1, np.int64)
        trans_of_row = np.full(len(ep), -1, np.int64)
        trans_of_row[split.rows] = np.arange(len(split.rows))
        for i, (a, b) in enumerate(zip(starts, ends)):
            self.frame[i, :b - a] = np.arange(a, b)
            self.trans[i, :b - a] = trans_of_row[a:b]
        self.split = split

    def __len__(self):
        return len(self.frame)

    def batch(self, idx, pad_to=None):
        """The episodes idx; with `pad_to`, only as many steps as the longest of them needs, rounded up to a
        multiple of pad_to (fewer padded steps to compute, few sequence lengths to compile)."""
        f = self.frame[idx]
        if pad_to:
            longest = int((f >= 0).sum(1).max())
            f = f[:, :min(f.shape[1], -(-longest // pad_to) * pad_to)]
        valid = f >= 0
        safe = np.where(valid, f, 0)
        return {"obs": self.split.image[safe], "u": np.where(valid[..., None], self.split.u[safe], 0.0),
                "valid": valid.astype(np.float32), "trans": self.trans[idx][:, :f.shape[1]]}


def flat_dynamics(model, params, cfg):
    """z = (h, s) [B, deter + stoch], u -> (h', prior mean) concatenated: the bundle's dynamics on flat latents."""
    def dyn(z, u):
        h, mean, _ = model.apply({"params": params}, z[:, :cfg.deter], z[:, cfg.deter:], u, method=Rssm.imagine)
        return jnp.concatenate([h, mean], -1)
    return dyn


def filter_fn(model, cfg):
    """(params, obs [E, T], u [E, T, 1]) -> (h [E, T, deter], posterior mean [E, T, stoch]): the exported encoder's
    recursion (posterior means carried, as `oodtool encode` does)."""
    def run(params, obs, u):
        e, t = obs.shape[:2]
        emb = model.apply({"params": params}, obs.reshape((e * t,) + obs.shape[2:]), method=Rssm.embed)
        emb = emb.reshape(e, t, -1).transpose(1, 0, 2)
        u_prev = jnp.concatenate([jnp.zeros_like(u[:, :1]), u[:, :-1]], 1).transpose(1, 0, 2)

        def step(carry, x):
            h, s = carry
            em, up = x
            h = model.apply({"params": params}, h, s, up, method=Rssm.core)
            mean, _ = model.apply({"params": params}, h, em, method=Rssm.posterior)
            return (h, mean), (h, mean)

        init = (jnp.zeros((e, cfg.deter)), jnp.zeros((e, cfg.stoch)))
        _, (h, s) = jax.lax.scan(step, init, (emb, u_prev))
        return h.transpose(1, 0, 2), s.transpose(1, 0, 2)
    return run


def seq_losses(model, params, batch, reg_mask, lam, key, lcfg, with_reg, anneal=1.0, reg_part="all"):
    """-> (total, metrics) over whole episodes. batch: Episodes.batch (obs [B, T] uint8, u [B, T, 1], valid [B, T]);
    reg_mask [B, T]: 1 at the high-support transitions. The terms and weights are model.losses', per valid step.

    `reg_part` "deter" puts the hinge on the h part of J_u F alone: on the whole of it, the optimizer raised the
    prior mean's response (the stochastic part holds nearly all of the latent's variance), which E_z charges for."""
    cfg = model.cfg
    obs, u, valid = batch["obs"], batch["u"], batch["valid"]
    b, t = valid.shape
    p = {"params": params}
    emb = model.apply(p, obs.reshape((b * t,) + obs.shape[2:]), method=Rssm.embed).reshape(b, t, -1)
    eps = jax.random.normal(key, (t, b, cfg.stoch))
    u_prev = jnp.concatenate([jnp.zeros_like(u[:, :1]), u[:, :-1]], 1)

    def step(carry, x):
        h, s = carry
        em, up, ep = x
        h = model.apply(p, h, s, up, method=Rssm.core)
        mu_q, std_q = model.apply(p, h, em, method=Rssm.posterior)
        mu_p, std_p = model.apply(p, h, method=Rssm.prior)
        s = mu_q + std_q * ep
        return (h, s), (h, s, mu_q, std_q, mu_p, std_p)

    init = (jnp.zeros((b, cfg.deter)), jnp.zeros((b, cfg.stoch)))
    xs = (emb.transpose(1, 0, 2), u_prev.transpose(1, 0, 2), eps)
    _, outs = jax.lax.scan(step, init, xs)
    h, s, mu_q, std_q, mu_p, std_p = (a.transpose(1, 0, 2).reshape(b * t, -1) for a in outs)
    v = valid.reshape(-1)
    nv = jnp.maximum(jnp.sum(v), 1.0)
    vmean = lambda x: jnp.sum(x * v) / nv  # noqa: E731

    recon = model.apply(p, h, s, method=Rssm.decode)
    target = obs.reshape((b * t,) + obs.shape[2:]).astype(jnp.float32) / 255.0
    l_recon = vmean(jnp.sum((recon - target) ** 2, axis=(1, 2, 3)))
    l_kl = vmean(gauss_kl(mu_q, std_q, 0.0, 1.0))
    sg = jax.lax.stop_gradient
    kl_dyn = gauss_kl(sg(mu_q), sg(std_q), mu_p, std_p)
    kl_rep = gauss_kl(mu_q, std_q, sg(mu_p), sg(std_p))
    l_dyn = vmean(jnp.maximum(kl_dyn, lcfg.free_bits))
    l_rep = vmean(jnp.maximum(kl_rep, lcfg.free_bits))
    total = (lcfg.recon_weight * l_recon + anneal * (lcfg.kl_weight * l_kl + lcfg.rep_weight * l_rep)
             + lcfg.dyn_weight * l_dyn)
    # E_z over transitions: steps t >= 1 (their prior is the dynamics of step t - 1).
    later = v * (jnp.arange(b * t) % t > 0)
    ez = jnp.sum(jnp.sum((mu_p - sg(mu_q)) ** 2, -1) * later) / jnp.maximum(jnp.sum(later), 1.0)
    metrics = {"recon": l_recon, "kl": l_kl, "dyn": vmean(kl_dyn), "rep": vmean(kl_rep), "ez": ez}
    if with_reg:
        z = jnp.concatenate([h, s], -1)
        dyn = flat_dynamics(model, params, cfg)
        if reg_part == "deter":
            dyn = (lambda f: lambda zz, uu: f(zz, uu)[:, :cfg.deter])(dyn)
        elif reg_part != "all":
            raise ValueError(f"reg_part must be 'all' or 'deter', not {reg_part!r}")
        sq = sr.control_jacobian_sqnorm(dyn, z, u.reshape(b * t, -1))
        m = reg_mask.reshape(-1)
        total = total + lam * sr.hinge(sq, lcfg.g, m)
        metrics["reg"] = sr.hinge(sq, lcfg.g, m)
        metrics["jac"] = jnp.sum(sq * m) / jnp.maximum(jnp.sum(m), 1.0)
    metrics["total"] = total
    return total, metrics
