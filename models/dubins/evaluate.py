"""What a Dubins run reports: the latent scale, E_z, reconstruction, the control
sensitivity near the obstacle and in the far field, and the true response.

All latents here are posterior means mu (what the exported encoder gives), and
the dynamics is its mean F (what the exported dynamics and JVP graphs give).

- Latent scale: the per-dim variance of mu over the training images.
- E_z: mean over test transitions of (F(mu_t, u_t) - mu_{t+1})^2, per dim
  (`ez`) and summed over dims (`ez_sqnorm`): the prior against the posterior,
  as in the paper's appendix table.
- Reconstruction: the decoder's image from mu_t against o_t on test, per pixel
  (`recon_mse`) and summed per image (`recon_sse`), images in [0, 1].
- Sensitivity: ||J_u F(mu_t, u_t)||_F^2 (exact, Du = 1) on the test
  transitions, averaged over near-obstacle (`near` == 1) and far-field samples.
- Response (test): at each perturbation level, the model's response
  ||F(mu_t, u') - F(mu_t, u_t)||^2 and the true response ||enc(o'_{t+1}) -
  enc(o_{t+1})||^2 (the encoder applied to the rendered successor under u'),
  each divided by |u' - u_t|^2 so that levels compare with ||J||^2; near/far.
"""

import jax
import jax.numpy as jnp
import numpy as np

import sensitivity_reg as sr


class Fns:
    """Jitted, chunked evaluation functions of one trained model."""

    def __init__(self, encode, dynamics, decode, chunk=1024):
        self.chunk = chunk
        self._mu = jax.jit(lambda o: encode(o)[0])
        self._mu_std = jax.jit(encode)
        self._dyn = jax.jit(lambda z, u: dynamics(z, u)[0])
        self._dec = jax.jit(decode)
        self._jac = jax.jit(lambda z, u: sr.control_jacobian_sqnorm(lambda zz, uu: dynamics(zz, uu)[0], z, u))

    def _chunked(self, fn, *arrays):
        outs = [np.asarray(fn(*(a[i:i + self.chunk] for a in arrays))) for i in range(0, len(arrays[0]), self.chunk)]
        return np.concatenate(outs, axis=0)

    def mu(self, images):
        return self._chunked(self._mu, images)

    def std(self, images):
        return self._chunked(lambda o: self._mu_std(o)[1], images)

    def dyn(self, z, u):
        return self._chunked(self._dyn, z, u)

    def jac(self, z, u):
        return self._chunked(self._jac, z, u)

    def recon_err(self, images):
        def err(o):
            z = self._mu(o)
            return jnp.sum((self._dec(z) - o.astype(jnp.float32) / 255.0) ** 2, axis=(1, 2, 3))
        return self._chunked(err, images)


def _near_far(x, near):
    near = np.asarray(near).astype(bool)
    return {"near": float(np.mean(x[near])) if near.any() else None,
            "far": float(np.mean(x[~near])) if (~near).any() else None,
            "all": float(np.mean(x))}


def latent_scale(fns, images):
    mu = fns.mu(images)
    var = mu.var(axis=0)
    std = fns.std(images[:: max(1, len(images) // 4096)])
    return {"per_dim_var": [round(float(v), 5) for v in var], "mean_var": float(var.mean()),
            "active_dims": int((var > 0.1).sum()), "mean_posterior_std": float(std.mean())}, mu


def true_response(fns, split, rows=None):
    """The encoder's response to the control in the data (test-split keys):
    per level, mean over `rows` of ||enc(o'_p) - enc(o')||^2 / |du_p|^2, and the
    same for the model, near/far. Levels where |du| < 1e-6 (clipped at the
    bound) are skipped per sample."""
    a = split.arrays
    rows = split.rows if rows is None else rows
    z = fns.mu(a["image"][rows])
    u = a["u"][rows].astype(np.float32)
    z_next = fns.mu(a["image_next"][rows])
    f = fns.dyn(z, u)
    near = a["near"][rows]
    out = []
    for p, level in enumerate(np.asarray(a["du_levels"]).reshape(-1)):
        up = a["u_perturbed"][rows, p].astype(np.float32)
        du2 = np.sum((up - u) ** 2, axis=1)
        ok = du2 > 1e-12
        e_true = np.sum((fns.mu(a["image_next_perturbed"][rows, p]) - z_next) ** 2, axis=1)
        e_model = np.sum((fns.dyn(z, up) - f) ** 2, axis=1)
        t, m = e_true[ok] / du2[ok], e_model[ok] / du2[ok]
        out.append({"du": float(level), "n": int(ok.sum()), "true": _near_far(t, near[ok]),
                    "model": _near_far(m, near[ok]),
                    "model_over_true": _near_far(m, near[ok])["all"] / max(_near_far(t, near[ok])["all"], 1e-30)})
    return out


def evaluate(fns, train, test, g):
    scale, _ = latent_scale(fns, train.image)
    rows = test.rows
    z, u = fns.mu(test.image[rows]), test.u[rows]
    z_next = fns.mu(test.image[rows + 1])
    f = fns.dyn(z, u)
    err = (f - z_next) ** 2
    jac = fns.jac(z, u)
    recon = fns.recon_err(test.image)
    near = test.label("near")
    result = {
        "latent_scale": scale,
        "ez": float(err.mean()),
        "ez_sqnorm": float(err.sum(1).mean()),
        "ez_sqnorm_near_far": _near_far(err.sum(1), near),
        "recon_mse": float(recon.mean() / np.prod(test.image.shape[1:])),
        "recon_sse": float(recon.mean()),
        "jac_sqnorm_test": {**_near_far(jac, near), "median_near": float(np.median(jac[near == 1])) if (near == 1).any() else None,
                            "median_far": float(np.median(jac[near == 0])) if (near == 0).any() else None},
        "jac_sqnorm_test_expert": _near_far(jac, test.label("expert")),  # "near" = expert here
        "response_test": true_response(fns, test),
    }
    if g is not None:
        result["frac_test_jac_above_g"] = _near_far((jac >= g).astype(np.float64), near)
    return result


def support_report(sched, fns, train, g):
    """The high-support set's make-up and the sensitivity inside/outside it."""
    z = fns.mu(train.image[train.rows])
    jac = fns.jac(z, train.u[train.rows])
    m = sched.mask
    out = {"step": sched.last_refresh, "size": int(m.sum()), "n": int(m.size),
           "labels": sched.stats({"near": train.label("near"), "expert": train.label("expert")}),
           "jac_sqnorm_train": {"in_set": float(jac[m].mean()), "out_of_set": float(jac[~m].mean())}}
    if g is not None:
        out["frac_in_set_jac_above_g"] = float((jac[m] >= g).mean())
    return out
