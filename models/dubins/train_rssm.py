"""Train the recurrent Dubins world model (rssm.py), vanilla or regularized.

    deps/pyenv/bin/python models/dubins/train_rssm.py --data DIR --seed 0 --lam 0 --variant rssm
    deps/pyenv/bin/python models/dubins/train_rssm.py --data DIR --seed 0 --lam 10 --g 0.5 --support zu \\
        --u-scale 4 --variant rssm_g0.5 --ckpt-dir target/dubins/ckpt --export target/dubins/bundles/rssm_g0.5_seed0

Minibatches are whole episodes (`--episodes` per step, padded to the longest),
drawn by (seed, step) as train.py draws transitions. The regularizer is
train.py's: after `--warmup-frac` of the steps the high-support set (the
`--beta` fraction of training transitions ranked by the k-NN distance of their
filtered latent, in (z, u) with `--support zu`) is recomputed every
`--refresh-frac`, and lam * max(0, g - ||J_u F||^2) is applied to the
high-support transitions of each minibatch. F is the bundle's dynamics, (h, s,
u) -> (h', prior mean), so ||J_u F||^2 counts both parts. The margin is
`--g` (latent units squared per rad/s squared).

Writes `--json` (default models/dubins/runs/<variant>_seed<S>.json): E_z (the
prior mean against the posterior mean of the successor, summed over dims, on
test transitions; the h parts agree by construction), reconstruction,
||J_u F||^2 near/far, the latent's scale, the high-support set; with
`--export DIR` the bundle, checked against JAX in onnxruntime.
"""

import argparse
import dataclasses
import math
import os
import sys
import time

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, HERE)
sys.path.insert(0, os.path.dirname(HERE))

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
import optax  # noqa: E402

import sensitivity_reg as sr  # noqa: E402
from data import Split  # noqa: E402
from evaluate import _near_far  # noqa: E402
from model import LossConfig  # noqa: E402
from rssm import Episodes, Rssm, RssmConfig, filter_fn, flat_dynamics, init_params, seq_losses  # noqa: E402
from train import StepLog, WarmupCheckpoint, write_run  # noqa: E402


def parse_args(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    a = p.add_argument
    a("--data", required=True, help="folder with train.npz, test.npz")
    a("--variant", default=None, help="run name (default: rssm if --lam is 0, else rssm_reg)")
    a("--seed", type=int, default=0)
    a("--steps", type=int, default=3000)
    a("--episodes", type=int, default=4, help="episodes per minibatch")
    a("--length", type=int, default=64, help="sequence length episodes are padded to (at least the longest; "
                                           "`dubins generate` episodes have at most 64 steps)")
    a("--lr", type=float, default=1e-3)
    a("--lr-decay", choices=["none", "cosine"], default="none",
      help="cosine: after the warm-up the learning rate falls along a half cosine to --lr-final of --lr at the "
           "last step, so that the model compared at the end is not one noisy step of many (the warm-up, and so "
           "its checkpoint, are unchanged)")
    a("--lr-final", type=float, default=0.1, help="the last step's learning rate, as a fraction of --lr")
    a("--deter", type=int, default=32)
    a("--stoch", type=int, default=16)
    a("--embed", type=int, default=64)
    a("--kl", type=float, default=0.1, help="weight of KL(q(s|h, o) || N(0, I)): fixes the stochastic part's scale")
    a("--free-bits", type=float, default=1.0)
    a("--anneal-frac", type=float, default=0.4,
      help="ramp the KL to N(0, I) and the rep loss up over this fraction of the steps (at 0.1 of 4000, s "
           "collapsed to the prior before the decoder found the car)")
    a("--recon-weight", type=float, default=50.0)
    a("--lam", type=float, default=0.0)
    a("--g", type=float, default=0.0, help="margin on ||J_u F||^2")
    a("--reg-part", choices=["all", "deter"], default="all",
      help="the part of J_u F the hinge is on: all of it, or the deterministic state's (rssm.seq_losses says why)")
    a("--beta", type=float, default=0.3)
    a("--k", type=int, default=20)
    a("--support", choices=["z", "zu"], default="z")
    a("--u-scale", type=float, default=1.0)
    a("--warmup-frac", type=float, default=0.5)
    a("--refresh-frac", type=float, default=0.05)
    a("--json")
    a("--export")
    a("--ckpt-dir")
    a("--log-every", type=int, default=100)
    args = p.parse_args(argv)
    if args.lam > 0 and args.g <= 0:
        p.error("--lam > 0 needs a margin --g > 0")
    return args


class Trainer(WarmupCheckpoint):
    CKPT_PREFIX = "rssm_warmup"

    def __init__(self, args, train):
        self.args = args
        self.cfg = RssmConfig(deter=args.deter, stoch=args.stoch, embed=args.embed)
        init_key, self.noise_key = jax.random.split(jax.random.PRNGKey(args.seed))
        self.model, self.params = init_params(self.cfg, init_key, train.image)
        self.opt = optax.chain(optax.clip_by_global_norm(100.0), optax.adam(args.lr))
        self.opt_state = self.opt.init(self.params)
        self.lcfg = LossConfig(recon_weight=args.recon_weight, kl_weight=args.kl, free_bits=args.free_bits)
        self.anneal_steps = int(round(args.anneal_frac * args.steps))
        model = self.model

        def make_step(with_reg):
            def step(params, opt_state, batch, mask, key, g, lam, anneal, lr_scale):
                lcfg = dataclasses.replace(self.lcfg, g=g)
                (_, metrics), grads = jax.value_and_grad(
                    lambda p: seq_losses(model, p, batch, mask, lam, key, lcfg, with_reg, anneal, args.reg_part),
                    has_aux=True)(params)
                updates, opt_state = self.opt.update(grads, opt_state, params)
                # Adam's step is proportional to its learning rate: scaling the step is the schedule.
                updates = jax.tree.map(lambda u: u * lr_scale, updates)
                return optax.apply_updates(params, updates), opt_state, metrics
            return jax.jit(step)

        self.step_plain, self.step_reg = make_step(False), make_step(True)
        self._filter = jax.jit(filter_fn(model, self.cfg))

    def latents(self, eps, chunk=64):
        """Filtered latents z = (h, posterior mean) of every transition of `eps`, in data.Split's row order."""
        n = int((eps.trans >= 0).sum())
        z = np.zeros((n, self.cfg.deter + self.cfg.stoch), np.float32)
        z_next = np.zeros_like(z)
        for i in range(0, len(eps), chunk):
            idx = np.arange(i, min(i + chunk, len(eps)))
            b = eps.batch(np.pad(idx, (0, chunk - len(idx)), mode="edge"))
            h, s = (np.asarray(a)[:len(idx)] for a in self._filter(self.params, b["obs"], b["u"]))
            zz = np.concatenate([h, s], -1)
            tr = b["trans"][:len(idx)]
            at = tr >= 0
            z[tr[at]] = zz[at]
            z_next[tr[at]] = np.concatenate([zz[:, 1:], zz[:, :1]], 1)[at]  # step t + 1 of the same episode
        return z, z_next

    def lr_scale(self, step, warmup):
        """The learning rate at `step` as a fraction of --lr."""
        a = self.args
        if a.lr_decay == "none" or step < warmup or a.steps - 1 <= warmup:
            return 1.0
        done = (step - warmup) / (a.steps - 1 - warmup)
        return a.lr_final + (1.0 - a.lr_final) * 0.5 * (1.0 + math.cos(math.pi * done))

    def fingerprint_model(self):
        a = self.args
        return {"cfg": dataclasses.asdict(self.cfg), "episodes": a.episodes, "length": a.length}


def evaluate(tr, train_eps, test_eps, g):
    """E_z, reconstruction, ||J_u F||^2 near/far on test transitions; the latent scale over train transitions."""
    test = test_eps.split
    z_tr, _ = tr.latents(train_eps)
    z, z_next = tr.latents(test_eps)
    u = test.u[test.rows]
    dyn = flat_dynamics(tr.model, tr.params, tr.cfg)
    # Du = 1: the tangent along v = 1 is J_u F itself, split into its h and s parts below.
    jvp = jax.jit(lambda zz, uu: jax.jvp(lambda x: dyn(zz, x), (uu,), (jnp.ones_like(uu),)))
    chunks = range(0, len(z), 1024)
    pieces = [jvp(z[i:i + 1024], u[i:i + 1024]) for i in chunks]
    f = np.concatenate([np.asarray(a) for a, _ in pieces])
    tangent = np.concatenate([np.asarray(t) for _, t in pieces])
    d = tr.cfg.deter
    jac = np.sum(tangent ** 2, 1)
    jac_deter = np.sum(tangent[:, :d] ** 2, 1)
    err = (f - z_next) ** 2
    dec = jax.jit(lambda zz: tr.model.apply({"params": tr.params}, zz[:, :d], zz[:, d:], method=Rssm.decode))
    img = test.image[test.rows]
    recon = np.concatenate([np.sum((np.asarray(dec(z[i:i + 1024])) - img[i:i + 1024] / 255.0) ** 2, axis=(1, 2, 3))
                            for i in chunks])
    near = test.label("near")
    var = z_tr.var(axis=0)
    out = {
        "latent_scale": {"deter_mean_var": float(var[:d].mean()), "stoch_mean_var": float(var[d:].mean()),
                         "per_dim_var": [round(float(x), 5) for x in var]},
        "ez": float(err.mean()), "ez_sqnorm": float(err.sum(1).mean()), "ez_sqnorm_near_far": _near_far(err.sum(1), near),
        "ez_deter_max": float(np.abs(f[:, :d] - z_next[:, :d]).max()),
        "recon_mse": float(recon.mean() / np.prod(img.shape[1:])), "recon_sse": float(recon.mean()),
        "jac_sqnorm_test": {**_near_far(jac, near), "median_near": float(np.median(jac[near == 1])),
                            "median_far": float(np.median(jac[near == 0]))},
        "jac_sqnorm_deter_test": _near_far(jac_deter, near),
    }
    if g:
        out["frac_test_jac_above_g"] = _near_far((jac >= g).astype(np.float64), near)
    return out, z_tr


def export(tr, out_dir, name, test_eps):
    """The recurrent bundle (uint8 image -> (deter, stoch)), checked against the JAX filter on test episodes."""
    from oodtool_export import export_recurrent_gaussian_bundle
    import onnxruntime as ort
    from model import U_MAX

    m, p, c = tr.model, {"params": tr.params}, tr.cfg
    observe = lambda h, s, u, o: m.apply(p, h, s, u, o, method=Rssm.observe)[:2]  # noqa: E731
    imagine = lambda h, s, u: m.apply(p, h, s, u, method=Rssm.imagine)[:2]  # noqa: E731
    export_recurrent_gaussian_bundle(out_dir, observe=observe, imagine=imagine, obs_shape=(32, 32, 3), deter=c.deter,
                                     stoch=c.stoch, du=1, u_low=[-U_MAX], u_high=[U_MAX], name=name,
                                     obs_name="image", obs_dtype="uint8")
    sess = ort.InferenceSession(os.path.join(out_dir, "observe.onnx"), providers=["CPUExecutionProvider"])
    b = test_eps.batch(np.arange(min(16, len(test_eps))))
    h_jax, s_jax = (np.asarray(a) for a in tr._filter(tr.params, b["obs"], b["u"]))
    h, s = np.zeros((len(h_jax), c.deter), np.float32), np.zeros((len(h_jax), c.stoch), np.float32)
    u_prev = np.zeros((len(h_jax), 1), np.float32)
    worst = 0.0
    for t in range(b["obs"].shape[1]):
        h, s = sess.run(["deter", "stoch"], {"deter_prev": h, "stoch_prev": s, "u_prev": u_prev, "image": b["obs"][:, t]})
        v = b["valid"][:, t] > 0
        worst = max(worst, float(np.abs(h - h_jax[:, t])[v].max(initial=0)), float(np.abs(s - s_jax[:, t])[v].max(initial=0)))
        u_prev = b["u"][:, t]
    return {"dir": out_dir, "filter_max_abs_diff": worst}


def main(argv=None):
    args = parse_args(argv)
    variant = args.variant or ("rssm" if args.lam == 0 else "rssm_reg")
    out_json = args.json or os.path.join(HERE, "runs", f"{variant}_seed{args.seed}.json")
    t_start = time.time()
    train, test = Split(os.path.join(args.data, "train.npz")), Split(os.path.join(args.data, "test.npz"))
    train_eps, test_eps = Episodes(train, args.length), Episodes(test, args.length)
    warmup = int(round(args.warmup_frac * args.steps))
    every = max(1, int(round(args.refresh_frac * args.steps)))
    print(f"[{variant} seed {args.seed}] {len(train_eps)} train episodes ({len(train)} transitions); {args.steps} "
          f"steps of {args.episodes} episodes, warm-up {warmup}, refresh every {every}", flush=True)
    tr = Trainer(args, train)
    sched = sr.SupportSchedule(warmup, every, beta=args.beta, k=args.k, use_control=args.support == "zu",
                               u_scale=args.u_scale)
    u_train = train.u[train.rows]
    labels = {"near": train.label("near"), "expert": train.label("expert")}
    refreshes = []
    ckpt, start = tr.resume(warmup)
    t_train = time.time()
    log = StepLog(args.log_every, args.steps, t_start)
    for step in range(start, args.steps):
        if step == warmup and ckpt and not os.path.exists(ckpt):
            tr.save(ckpt)
        reg = args.lam > 0 and sched.active(step)
        if reg and sched.due(step):
            t0 = time.time()
            sched.refresh(step, tr.latents(train_eps)[0], u_train)
            st = sched.stats(labels)
            refreshes.append({"step": step, "seconds": round(time.time() - t0, 2), "labels": st})
            print(f"  refresh at {step} ({time.time() - t0:.1f}s): near {st['near']['in_set']:.3f} "
                  f"(base {st['near']['base']:.3f}), expert {st['expert']['in_set']:.3f}", flush=True)
        idx = np.random.default_rng([args.seed, step]).integers(0, len(train_eps), size=args.episodes)
        batch = train_eps.batch(idx, pad_to=16)
        tr_idx = batch.pop("trans")
        key = jax.random.fold_in(tr.noise_key, step)
        anneal = jnp.float32(min(1.0, step / tr.anneal_steps) if tr.anneal_steps else 1.0)
        lr_scale = jnp.float32(tr.lr_scale(step, warmup))
        if reg:
            mask = np.where(tr_idx >= 0, sched.batch_mask(np.maximum(tr_idx, 0).reshape(-1)).reshape(tr_idx.shape), 0.0)
            tr.params, tr.opt_state, m = tr.step_reg(tr.params, tr.opt_state, batch, mask.astype(np.float32), key,
                                                     jnp.float32(args.g), jnp.float32(args.lam), anneal, lr_scale)
        else:
            tr.params, tr.opt_state, m = tr.step_plain(tr.params, tr.opt_state, batch,
                                                       np.zeros(tr_idx.shape, np.float32), key, jnp.float32(0.0),
                                                       jnp.float32(0.0), anneal, lr_scale)
        log.add(step, m)
    jax.block_until_ready(tr.params)
    train_seconds = time.time() - t_train

    result = {"variant": variant, "seed": args.seed, "config": vars(args), "model": dataclasses.asdict(tr.cfg),
              "kind": "recurrent", "loss": dataclasses.asdict(dataclasses.replace(tr.lcfg, g=args.g)), "g": args.g,
              "resumed_from_warmup": start > 0, "steps_run": args.steps - start,
              "train_seconds": round(train_seconds, 1), "jax": jax.__version__}
    metrics, z_tr = evaluate(tr, train_eps, test_eps, args.g)
    result.update(metrics)
    final = sr.SupportSchedule(0, 1, beta=args.beta, k=args.k, use_control=args.support == "zu", u_scale=args.u_scale)
    final.refresh(args.steps, z_tr, u_train)
    result["support_final"] = {"size": int(final.mask.sum()), "labels": final.stats(labels)}
    result["refreshes"] = refreshes
    if args.export:
        result["export"] = export(tr, args.export, f"dubins-{variant}-seed{args.seed}", test_eps)
        print(f"  exported {args.export}: filter vs JAX max abs diff {result['export']['filter_max_abs_diff']:.3g}",
              flush=True)
    result["total_seconds"] = round(time.time() - t_start, 1)
    write_run(out_json, result)
    return result


if __name__ == "__main__":
    main()
