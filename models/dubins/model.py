"""The Dubins world model: a Markov, DreamerV3-style latent model on 32x32 images.

- Encoder  o (uint8 [B, 32, 32, 3]) -> q(z | o) = N(mu, std^2): conv, kernel 4,
  stride 2, depth d, 2d, 4d down to 4x4, then an MLP; SiLU and LayerNorm
  throughout. The image is scaled to [0, 1] inside, so the exported encoder
  takes the raw uint8 image. The bundle's latent is the posterior mean mu.
- Dynamics (z, u) -> p(z' | z, u) = N(F(z, u), s(z, u)^2): an MLP residual on z
  (F = z + MLP(z, u)). F is the mean the regularizer and the bundle use.
- Decoder  z -> image in [0, 1]: Gaussian keypoints drawn on a background (see Decoder).

The latent's scale is fixed by KL(q(z|o) || N(0, I)) (weight `kl_weight`), and
optionally also by `latent_norm="layernorm"`: mu is a LayerNorm without scale or
offset, so every sample's mu has zero mean and unit mean square across its
dims. Without a fixed scale the regularizer's margin g (squared latent units)
could be met by stretching the latent instead of by responding to u.

`losses` is the training objective: sum-of-squares reconstruction of o_t
from its posterior sample, the KL to N(0, I), and DreamerV3's balanced
dyn/rep KLs between the prior p(z_{t+1} | z_t, u_t) and the posterior
q(z_{t+1} | o_{t+1}) with stop-gradients and free bits, plus lam * L_reg from
models/sensitivity_reg.py on the high-support samples of the minibatch.
"""

import dataclasses
import functools

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np

import sensitivity_reg as sr

U_MAX = 1.25


@dataclasses.dataclass(frozen=True)
class ModelConfig:
    dz: int = 16
    depth: int = 8  # conv channels of the first layer (then 2x, 4x)
    hidden: int = 128  # encoder MLP width
    coord_conv: bool = False  # pixel coordinates as two extra input channels of the encoder
    keypoints: int = 8  # Gaussian keypoints of the decoder
    dec_width: int = 16  # per-pixel width of the decoder's colour layer
    dyn_hidden: int = 256
    dyn_layers: int = 2
    latent_norm: str = "none"  # "none" or "layernorm" (on mu)
    min_std: float = 0.01  # posterior and prior std floor


class Linear(nn.Module):
    """A dense layer in plain jnp. (jax2onnx replaces flax's own Dense and
    LayerNorm by primitives without a differentiation rule, so the JVP graph
    could not be exported through them.)"""
    features: int
    kernel_scale: float = 1.0

    @nn.compact
    def __call__(self, x):
        kernel = self.param("kernel", nn.initializers.variance_scaling(self.kernel_scale, "fan_in", "truncated_normal"),
                            (x.shape[-1], self.features))
        bias = self.param("bias", nn.initializers.zeros, (self.features,))
        return x @ kernel + bias


class Norm(nn.Module):
    """LayerNorm over the last axis in plain jnp (see Linear); `affine=False`
    is the bare normalisation (zero mean, unit mean square)."""
    affine: bool = True
    eps: float = 1e-5

    @nn.compact
    def __call__(self, x):
        mean = jnp.mean(x, axis=-1, keepdims=True)
        var = jnp.mean(jnp.square(x - mean), axis=-1, keepdims=True)
        y = (x - mean) * jax.lax.rsqrt(var + self.eps)
        if self.affine:
            y = y * self.param("scale", nn.initializers.ones, (x.shape[-1],)) + self.param(
                "bias", nn.initializers.zeros, (x.shape[-1],))
        return y


def coord_grid(b, n):
    """[b, n, n, 2]: the pixel's (x, y) in [-1, 1], x along the width."""
    lin = jnp.linspace(-1.0, 1.0, n, dtype=jnp.float32)
    yy, xx = jnp.meshgrid(lin, lin, indexing="ij")
    return jnp.broadcast_to(jnp.stack([xx, yy], -1), (b, n, n, 2))


class Encoder(nn.Module):
    cfg: ModelConfig

    @nn.compact
    def __call__(self, obs):
        c = self.cfg
        x = obs.astype(jnp.float32) / 255.0
        # Standardise per pixel with constants from the training images (set by
        # init_params, never trained): the car is ~12 of 1024 pixels on a fixed
        # background, and on raw pixels every encoder tried (conv with or
        # without LayerNorm, an MLP) sat at the mean for hundreds of steps.
        mean = jax.lax.stop_gradient(self.param("input_mean", nn.initializers.zeros, (32, 32, 3)))
        scale = jax.lax.stop_gradient(self.param("input_scale", nn.initializers.ones, (32, 32, 3)))
        x = (x - mean) * scale
        if c.coord_conv:  # CoordConv: convs find a small object but are poor at saying where it is
            x = jnp.concatenate([x, coord_grid(x.shape[0], x.shape[1])], -1)
        for mult in (1, 2, 4):  # 32 -> 16 -> 8 -> 4
            x = nn.Conv(c.depth * mult, (4, 4), strides=(2, 2), padding="SAME")(x)
            x = nn.silu(Norm()(x))
        x = x.reshape((x.shape[0], -1))
        x = nn.silu(Norm()(Linear(c.hidden)(x)))
        mu = Linear(c.dz, name="mu")(x)
        if c.latent_norm == "layernorm":
            mu = Norm(affine=False, name="mu_norm")(mu)
        elif c.latent_norm != "none":
            raise ValueError(f"latent_norm must be 'none' or 'layernorm', not {c.latent_norm!r}")
        # A small initial std (about 0.02): with unit noise from the start the
        # decoder would learn to ignore z before the encoder has found the car.
        std = nn.softplus(Linear(c.dz, name="std")(x) - 4.0) + c.min_std
        return mu, std


class Decoder(nn.Module):
    """A Gaussian-keypoint decoder (as in Jakab et al. 2018's keypoint
    bottlenecks): an MLP maps z to K keypoints in the image plane, each is
    rendered as a Gaussian heatmap (learned width), and a per-pixel layer on
    the K heatmaps draws the colours on a learned background image.

    The car covers ~12 of the 1024 pixels. Transposed-conv, MLP and
    spatial-broadcast decoders all sat at the mean image (the car blurred
    away) for thousands of steps, even when fed the true state: drawing a small
    object at a coordinate is what such decoders are bad at (Liu et al. 2018,
    CoordConv). A Gaussian heatmap's gradient tells the keypoint where to move."""
    cfg: ModelConfig

    @nn.compact
    def __call__(self, z):
        c = self.cfg
        k = c.keypoints
        x = nn.silu(Norm()(Linear(c.hidden)(z)))
        x = nn.silu(Norm()(Linear(c.hidden)(x)))
        pts = jnp.tanh(Linear(2 * k, name="keypoints")(x)).reshape((z.shape[0], 1, 1, k, 2))
        log_width = self.param("log_width", nn.initializers.constant(np.log(0.3)), (k,))
        grid = coord_grid(1, 32)[:, :, :, None, :]  # [1, 32, 32, 1, 2]
        heat = jnp.exp(-jnp.sum((grid - pts) ** 2, -1) / (2.0 * jnp.exp(2.0 * log_width)))  # [B, 32, 32, K]
        h = nn.silu(Linear(c.dec_width)(heat))
        out = Linear(3, kernel_scale=0.01, name="colour")(jnp.concatenate([heat, h], -1))
        # The background starts at the mean training image (init_params).
        background = self.param("background", nn.initializers.zeros, (32, 32, 3))
        return out + background + 0.5


class Dynamics(nn.Module):
    cfg: ModelConfig

    @nn.compact
    def __call__(self, z, u):
        c = self.cfg
        x = jnp.concatenate([z, u / U_MAX], axis=-1)
        for _ in range(c.dyn_layers):
            x = nn.silu(Norm()(Linear(c.dyn_hidden)(x)))
        mean = z + Linear(c.dz, name="delta")(x)
        std = nn.softplus(Linear(c.dz, name="std")(x) - 1.0) + c.min_std
        return mean, std


class WorldModel(nn.Module):
    cfg: ModelConfig

    def setup(self):
        self.encoder = Encoder(self.cfg)
        self.decoder = Decoder(self.cfg)
        self.dynamics = Dynamics(self.cfg)

    def encode(self, obs):
        return self.encoder(obs)

    def decode(self, z):
        return self.decoder(z)

    def step(self, z, u):
        return self.dynamics(z, u)

    def __call__(self, obs, u):  # for init: touches every submodule
        mu, _ = self.encode(obs)
        return self.decode(mu), self.step(mu, u)


def image_stats(images, floor=0.1):
    """Per-pixel mean and 1 / (std + floor) of uint8 images in [0, 1] units."""
    x = images.astype(np.float32) / 255.0
    mean = x.mean(axis=0)
    return mean, 1.0 / (x.std(axis=0) + floor)


def init_params(cfg, key, images=None):
    """Random parameters; with `images` (uint8 training images) the encoder's
    input standardisation and the decoder's background start from their stats."""
    model = WorldModel(cfg)
    params = model.init(key, jnp.zeros((1, 32, 32, 3), jnp.uint8), jnp.zeros((1, 1), jnp.float32))["params"]
    if images is not None:
        mean, scale = image_stats(images)
        params = jax.tree_util.tree_map(lambda a: a, params)  # a mutable copy
        params["encoder"]["input_mean"] = jnp.asarray(mean)
        params["encoder"]["input_scale"] = jnp.asarray(scale)
        params["decoder"]["background"] = jnp.asarray(mean - 0.5)
    return model, params


# Pure functions of (params, ...) for evaluation and export.
def encode_fn(model, params):
    return lambda obs: model.apply({"params": params}, obs, method=WorldModel.encode)


def dynamics_fn(model, params):
    return lambda z, u: model.apply({"params": params}, z, u, method=WorldModel.step)


def decode_fn(model, params):
    return lambda z: model.apply({"params": params}, z, method=WorldModel.decode)


def gauss_kl(mu_q, std_q, mu_p, std_p):
    """KL(N(mu_q, std_q^2) || N(mu_p, std_p^2)) summed over the last axis."""
    return jnp.sum(jnp.log(std_p / std_q) + (std_q ** 2 + (mu_q - mu_p) ** 2) / (2.0 * std_p ** 2) - 0.5, axis=-1)


@dataclasses.dataclass(frozen=True)
class LossConfig:
    recon_weight: float = 50.0  # on the sum of squares: a Gaussian pixel likelihood with std 0.1
    kl_weight: float = 0.1  # KL(q(z|o) || N(0, I)): fixes the latent's scale
    dyn_weight: float = 0.5  # DreamerV3 balancing
    rep_weight: float = 0.1
    free_bits: float = 1.0  # nats, on the summed dyn/rep KLs (DreamerV3)
    g: float = 0.0  # regularizer margin on ||J_u F||_F^2


def losses(model, params, batch, reg_mask, lam, key, lcfg, with_reg, anneal=1.0):
    """-> (total, metrics). batch: obs [B] uint8, obs_next [B] uint8, u [B, 1].

    `anneal` in [0, 1] scales the KL to N(0, I) and the rep loss (the terms
    that compress the posterior): ramped up from 0 at the start of training,
    it lets the model find the few-pixel car as an autoencoder first."""
    b = batch["u"].shape[0]
    obs = jnp.concatenate([batch["obs"], batch["obs_next"]], axis=0)
    mu, std = model.apply({"params": params}, obs, method=WorldModel.encode)
    z = mu + std * jax.random.normal(key, mu.shape)
    # o_t is reconstructed from its posterior sample (o_{t+1} is the o_t of other transitions).
    recon = model.apply({"params": params}, z[:b], method=WorldModel.decode)
    target = batch["obs"].astype(jnp.float32) / 255.0
    l_recon = jnp.mean(jnp.sum((recon - target) ** 2, axis=(1, 2, 3)))
    l_kl = jnp.mean(gauss_kl(mu, std, 0.0, 1.0))
    z_t, mu_n, std_n = z[:b], mu[b:], std[b:]
    dyn = functools.partial(lambda p, zz, uu: model.apply({"params": p}, zz, uu, method=WorldModel.step), params)
    f, s = dyn(z_t, batch["u"])
    sg = jax.lax.stop_gradient
    kl_dyn = gauss_kl(sg(mu_n), sg(std_n), f, s)
    kl_rep = gauss_kl(mu_n, std_n, sg(f), sg(s))
    l_dyn = jnp.mean(jnp.maximum(kl_dyn, lcfg.free_bits))
    l_rep = jnp.mean(jnp.maximum(kl_rep, lcfg.free_bits))
    total = (lcfg.recon_weight * l_recon + anneal * (lcfg.kl_weight * l_kl + lcfg.rep_weight * l_rep)
             + lcfg.dyn_weight * l_dyn)
    metrics = {"recon": l_recon, "kl": l_kl, "dyn": jnp.mean(kl_dyn), "rep": jnp.mean(kl_rep),
               "ez": jnp.mean(jnp.sum((f - sg(mu_n)) ** 2, -1))}
    if with_reg:
        mean_dyn = lambda zz, uu: dyn(zz, uu)[0]
        sq = sr.control_jacobian_sqnorm(mean_dyn, z_t, batch["u"])  # Du = 1: exact (probes=None)
        l_reg = sr.hinge(sq, lcfg.g, reg_mask)
        total = total + lam * l_reg
        metrics["reg"] = l_reg
        metrics["jac"] = jnp.sum(sq * reg_mask) / jnp.maximum(jnp.sum(reg_mask), 1.0)
    metrics["total"] = total
    return total, metrics
