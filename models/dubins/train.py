"""Train a vanilla or a sensitivity-regularized Dubins world model.

    deps/pyenv/bin/python models/dubins/train.py --data DIR --probe PROBE/test.npz --seed 0 --lam 0    # vanilla
    deps/pyenv/bin/python models/dubins/train.py --data DIR --probe PROBE/test.npz --seed 0 --lam 0.4  # regularized

DIR holds train/cal/test.npz from `cargo run --release -p oodtool-dubins --
generate`. The model is in model.py; the objective is L = L_dyn + lam * L_reg
(models/sensitivity_reg.py): after a warm-up of `--warmup-frac` of the steps the
high-support set (the `--beta` fraction of training transitions with the
smallest k-NN distance of their freshly encoded latent, `--support zu` to rank
in (z, u) space) is recomputed every `--refresh-frac` of the steps, and the
hinge max(0, g - ||J_u F||^2) is applied to the high-support samples of each
minibatch (Du = 1, so the Jacobian norm is exact).

The margin g: `--g` sets it; otherwise `--g-mult` x a rule (`--g-rule`, see
G_RULES) evaluated at the warm-up step, in the latent's own squared units (the
latent's scale is held fixed by the KL to N(0, I), `--kl`, `--latent-norm`).
The default, "true", is the encoder's true response to the control, measured
on `--probe` (the test split of a data set generated with another seed, so no
training or test data choose it): the mean over its transitions of
||enc(o'_{t+1}) - enc(o_{t+1})||^2 / du^2, o' rendered under u + du at the level
`--g-du`. So the regularizer asks the high-support samples to respond to u at
least as much as the data do. Every rule's value is reported (`g_reference`);
the vanilla run (lam = 0) computes the same values at the same step.

Seeded end to end: parameters from PRNGKey(seed), posterior noise from
fold_in(key, step), minibatch of step s from numpy's default_rng([seed, s]).
Vanilla and regularized runs with one seed are therefore identical up to the
warm-up step, so a regularized run can start from the vanilla run's warm-up
checkpoint (`--ckpt-dir`; its fingerprint covers everything that shapes the
warm-up) instead of repeating it.

Writes `--json` (default models/dubins/runs/<variant>_seed<S>.json) and, with
`--export DIR`, the oodtool bundle, checked against JAX in onnxruntime.
"""

import argparse
import dataclasses
import hashlib
import json
import os
import sys
import time

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, HERE)
sys.path.insert(0, os.path.dirname(HERE))  # models/: oodtool_export, sensitivity_reg

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
import optax  # noqa: E402
from flax import serialization  # noqa: E402

import sensitivity_reg as sr  # noqa: E402
from data import Split, batch_indices  # noqa: E402
from evaluate import Fns, evaluate, support_report, true_response  # noqa: E402
from model import LossConfig, ModelConfig, WorldModel, decode_fn, dynamics_fn, encode_fn, init_params, losses  # noqa: E402


def parse_args(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    a = p.add_argument
    a("--data", required=True, help="folder with train.npz, test.npz")
    a("--probe", help="test.npz of an independent data seed: the true response (reported; sets g with --g-rule true)")
    a("--variant", help="run name (default: vanilla if --lam is 0, else regularized)")
    a("--seed", type=int, default=0)
    a("--steps", type=int, default=12000)
    a("--batch", type=int, default=32, help="transitions per minibatch (2x images)")
    a("--lr", type=float, default=1e-3)
    a("--dz", type=int, default=16)
    a("--depth", type=int, default=8)
    a("--hidden", type=int, default=128)
    a("--coord-conv", type=int, choices=[0, 1], default=0, help="pixel coordinates as extra encoder input channels")
    a("--keypoints", type=int, default=8, help="the decoder's Gaussian keypoints")
    a("--dec-width", type=int, default=16)
    a("--dyn-hidden", type=int, default=256)
    a("--dyn-layers", type=int, default=2)
    a("--kl", type=float, default=0.1, help="latent scale lever: weight of KL(q(z|o) || N(0, I))")
    a("--latent-norm", choices=["none", "layernorm"], default="none",
      help="latent scale lever: layernorm normalises mu per sample (zero mean, unit mean square)")
    a("--free-bits", type=float, default=1.0)
    a("--anneal-frac", type=float, default=0.1,
      help="ramp the KL to N(0, I) and the rep loss up from 0 over this fraction of the steps")
    a("--recon-weight", type=float, default=50.0, help="weight of the sum-of-squares reconstruction (1/(2 std^2))")
    a("--lam", type=float, default=0.0, help="regularizer weight (0: vanilla; the paper: 0.4)")
    a("--beta", type=float, default=0.3, help="high-support fraction")
    a("--k", type=int, default=20)
    a("--support", choices=["z", "zu"], default="z", help="rank support in z or in (z, u_scale * u)")
    a("--u-scale", type=float, default=1.0)
    a("--g", type=float, help="margin on ||J_u F||^2 (default: --g-mult x the true response at warm-up)")
    a("--g-rule", choices=sorted(G_RULES), default="true", help="how g is set at warm-up when --g is not given")
    a("--g-mult", type=float, default=1.0)
    a("--g-du", type=float, default=0.25,
      help="the probe's perturbation level g is measured at (small enough to be linear, large enough that the "
           "uint8 rendering resolves it)")
    a("--warmup-frac", type=float, default=0.5)
    a("--refresh-frac", type=float, default=0.05)
    a("--json", help="default: models/dubins/runs/<variant>_seed<S>.json")
    a("--export", help="write the bundle here")
    a("--ckpt-dir", help="save the warm-up checkpoint here, and start from a matching one")
    a("--log-every", type=int, default=250)
    return p.parse_args(argv)


def sha256_file(path):
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


DT = 0.05  # s, the Dubins time step: u moves the heading by DT * u

G_RULES = {
    "median": "the median of ||J_u F||^2 over the high-support set: the less sensitive half is lifted to the "
              "typical level",
    "true": "the true response ||enc(o'_{t+1}) - enc(o_{t+1})||^2 / du^2 on the probe set",
    "circle": "2 DT^2 x the mean per-dim variance of mu: the response of a latent that carries the heading as a "
              "circle of the latent's own scale",
}


def warmup_margins(args, tr, train, probe, sched, u_train):
    """The candidate margins g at the warm-up step (see G_RULES), and what they compare with."""
    fns = tr.fns()
    z = tr.encode_mu(train.image[train.rows])
    mask = sched.mask if sched is not None and sched.mask is not None else sr.SupportSchedule(
        0, 1, beta=args.beta, k=args.k, use_control=args.support == "zu", u_scale=args.u_scale).refresh(0, z, u_train)
    jac = fns.jac(z, u_train)
    out = {"candidates": {"median": float(np.median(jac[mask])), "circle": float(2 * DT ** 2 * z.var(axis=0).mean())},
           "jac_sqnorm_in_set": {"mean": float(jac[mask].mean()), "q10": float(np.quantile(jac[mask], 0.1)),
                                 "q90": float(np.quantile(jac[mask], 0.9))},
           "latent_mean_var": float(z.var(axis=0).mean())}
    if probe is not None:
        levels = true_response(fns, probe)
        resp = min(levels, key=lambda r: abs(r["du"] - args.g_du))
        out["candidates"]["true"] = resp["true"]["all"]
        out["probe_response"] = {"du": resp["du"], "true": resp["true"], "model": resp["model"]}
    return out


def write_run(path, result, tail=""):
    """Writes a run's JSON and prints its summary line (`tail` adds to it)."""
    os.makedirs(os.path.dirname(path), exist_ok=True)
    with open(path, "w") as f:
        json.dump(result, f, indent=1)
        f.write("\n")
    jt = result["jac_sqnorm_test"]
    print(f"[{result['variant']} seed {result['seed']}] done in {result['total_seconds']}s: E_z {result['ez']:.4g}, "
          f"recon mse {result['recon_mse']:.4g}, ||J||^2 near {jt['near']:.4g} far {jt['far']:.4g}{tail} -> {path}",
          flush=True)


class StepLog:
    """The training log: per-step metrics averaged over the last `every` steps, with the time per step."""

    def __init__(self, every, steps, t_start):
        self.every, self.steps, self.t_start = every, steps, t_start
        self.window, self.t_window, self.n = {}, time.time(), 0

    def add(self, step, metrics):
        for k, v in metrics.items():
            self.window[k] = self.window.get(k, 0.0) + v
        self.n += 1
        if (step + 1) % self.every == 0 or step + 1 == self.steps:
            vals = {k: float(v) / self.n for k, v in self.window.items()}
            ms = (time.time() - self.t_window) / self.n * 1000
            print(f"  step {step + 1:6d}  " + "  ".join(f"{k} {v:.4g}" for k, v in vals.items())
                  + f"  {ms:.0f} ms/step  {time.time() - self.t_start:.0f}s", flush=True)
            self.window, self.t_window, self.n = {}, time.time(), 0


class WarmupCheckpoint:
    """The warm-up checkpoint of a trainer with `args`, `params`, `opt_state`, `lcfg` and `anneal_steps`:
    everything that shapes steps [0, warmup) is in its fingerprint, the model's part from `fingerprint_model`."""
    CKPT_PREFIX = "warmup"

    def fingerprint(self, warmup):
        a = self.args
        keys = {"lcfg": {k: v for k, v in dataclasses.asdict(self.lcfg).items() if k != "g"},
                "seed": a.seed, "steps_before": warmup, "lr": a.lr, "anneal_steps": self.anneal_steps,
                "train_sha256": sha256_file(os.path.join(a.data, "train.npz")),
                "backend": jax.default_backend(), "jax": jax.__version__, **self.fingerprint_model()}
        return hashlib.sha256(json.dumps(keys, sort_keys=True).encode()).hexdigest()[:16]

    def resume(self, warmup):
        """(the checkpoint's path or None without --ckpt-dir, the first step to run): from the warm-up
        checkpoint when it exists."""
        if not self.args.ckpt_dir:
            return None, 0
        ckpt = self.ckpt_path(warmup)
        if warmup > 0 and os.path.exists(ckpt):
            self.load(ckpt)
            print(f"  resumed from the warm-up checkpoint {ckpt} (step {warmup})", flush=True)
            return ckpt, warmup
        return ckpt, 0

    def ckpt_path(self, warmup):
        return os.path.join(self.args.ckpt_dir,
                            f"{self.CKPT_PREFIX}_seed{self.args.seed}_{self.fingerprint(warmup)}.msgpack")

    def save(self, path):
        os.makedirs(os.path.dirname(path), exist_ok=True)
        with open(path + ".tmp", "wb") as f:
            f.write(serialization.to_bytes({"params": self.params, "opt_state": self.opt_state}))
        os.replace(path + ".tmp", path)

    def load(self, path):
        with open(path, "rb") as f:
            state = serialization.from_bytes({"params": self.params, "opt_state": self.opt_state}, f.read())
        self.params, self.opt_state = state["params"], state["opt_state"]


class Trainer(WarmupCheckpoint):
    def __init__(self, args, train):
        self.args = args
        self.mcfg = ModelConfig(dz=args.dz, depth=args.depth, hidden=args.hidden, dyn_hidden=args.dyn_hidden,
                                dyn_layers=args.dyn_layers, latent_norm=args.latent_norm,
                                coord_conv=bool(args.coord_conv), keypoints=args.keypoints, dec_width=args.dec_width)
        self.key = jax.random.PRNGKey(args.seed)
        init_key, self.noise_key = jax.random.split(self.key)
        self.model, self.params = init_params(self.mcfg, init_key, train.image)
        self.opt = optax.chain(optax.clip_by_global_norm(100.0), optax.adam(args.lr))
        self.opt_state = self.opt.init(self.params)
        self.train = train
        self.anneal_steps = int(round(args.anneal_frac * args.steps))
        self.lcfg = LossConfig(recon_weight=args.recon_weight, kl_weight=args.kl, free_bits=args.free_bits)
        model = self.model

        def make_step(with_reg):
            def step(params, opt_state, batch, mask, key, g, lam, anneal):
                lcfg = dataclasses.replace(self.lcfg, g=g)
                grad_fn = jax.value_and_grad(lambda p: losses(model, p, batch, mask, lam, key, lcfg, with_reg, anneal),
                                             has_aux=True)
                (_, metrics), grads = grad_fn(params)
                updates, opt_state = self.opt.update(grads, opt_state, params)
                return optax.apply_updates(params, updates), opt_state, metrics
            return jax.jit(step)

        self.step_plain, self.step_reg = make_step(False), make_step(True)
        self._mu = jax.jit(lambda p, o: model.apply({"params": p}, o, method=WorldModel.encode)[0])

    def encode_mu(self, images, chunk=1024):
        return np.concatenate([np.asarray(self._mu(self.params, images[i:i + chunk]))
                               for i in range(0, len(images), chunk)], axis=0)

    def fns(self):
        return Fns(encode_fn(self.model, self.params), dynamics_fn(self.model, self.params),
                   decode_fn(self.model, self.params))

    def fingerprint_model(self):
        return {"mcfg": dataclasses.asdict(self.mcfg), "batch": self.args.batch}


def main(argv=None):
    args = parse_args(argv)
    variant = args.variant or ("vanilla" if args.lam == 0 else "regularized")
    out_json = args.json or os.path.join(HERE, "runs", f"{variant}_seed{args.seed}.json")
    t_start = time.time()
    train = Split(os.path.join(args.data, "train.npz"))
    test = Split(os.path.join(args.data, "test.npz"))
    probe = Split(args.probe) if args.probe else None
    n = len(train)
    warmup = int(round(args.warmup_frac * args.steps))
    every = max(1, int(round(args.refresh_frac * args.steps)))
    print(f"[{variant} seed {args.seed}] {n} train transitions, {len(test)} test; {args.steps} steps of {args.batch}, "
          f"warm-up {warmup}, refresh every {every}; jax {jax.__version__} on {jax.default_backend()}", flush=True)
    if args.lam > 0 and args.g is None and args.g_rule == "true" and probe is None:
        sys.exit("--g-rule true (the default) needs --probe, or give --g")

    tr = Trainer(args, train)
    sched = sr.SupportSchedule(warmup, every, beta=args.beta, k=args.k, use_control=args.support == "zu",
                               u_scale=args.u_scale)
    u_train = train.u[train.rows]
    g, g_source, g_reference, refreshes = args.g, ("--g" if args.g is not None else None), None, []
    ckpt, start = tr.resume(warmup)

    t_train = time.time()
    log = StepLog(args.log_every, args.steps, t_start)
    for step in range(start, args.steps):
        reg = args.lam > 0 and sched.active(step)
        if reg and sched.due(step):
            t0 = time.time()
            sched.refresh(step, tr.encode_mu(train.image[train.rows]), u_train)
            st = sched.stats({"near": train.label("near"), "expert": train.label("expert")})
            refreshes.append({"step": step, "seconds": round(time.time() - t0, 2), "labels": st})
            print(f"  refresh at {step} ({time.time() - t0:.1f}s): near {st['near']['in_set']:.3f} "
                  f"(base {st['near']['base']:.3f}), expert {st['expert']['in_set']:.3f} "
                  f"(base {st['expert']['base']:.3f})", flush=True)
        if step == warmup:
            if ckpt and not os.path.exists(ckpt):
                tr.save(ckpt)
            # The margin's candidates, all in the latent's units at the moment the regularizer
            # switches on (identical in the vanilla run, which reports them as g_reference).
            g_reference = warmup_margins(args, tr, train, probe, sched if reg else None, u_train)
            if g is None:
                g = args.g_mult * g_reference["candidates"][args.g_rule]
                g_source = f"{args.g_mult} x {args.g_rule} at warm-up ({G_RULES[args.g_rule]})"
            print(f"  warm-up margins {g_reference['candidates']}; g = {g} ({g_source})", flush=True)
        idx = batch_indices(args.seed, step, n, args.batch)
        batch = train.batch(idx)
        key = jax.random.fold_in(tr.noise_key, step)
        anneal = jnp.float32(min(1.0, step / tr.anneal_steps) if tr.anneal_steps else 1.0)
        if reg:
            tr.params, tr.opt_state, m = tr.step_reg(tr.params, tr.opt_state, batch, sched.batch_mask(idx), key,
                                                     jnp.float32(g), jnp.float32(args.lam), anneal)
        else:
            tr.params, tr.opt_state, m = tr.step_plain(tr.params, tr.opt_state, batch, np.zeros(args.batch, np.float32),
                                                       key, jnp.float32(0.0), jnp.float32(0.0), anneal)
        log.add(step, m)
    jax.block_until_ready(tr.params)
    train_seconds = time.time() - t_train
    steps_run = args.steps - start

    t0 = time.time()
    fns = tr.fns()
    if g is None and g_reference is not None:  # vanilla: the g a regularized run would use
        g_eval = args.g_mult * g_reference["candidates"][args.g_rule]
    else:
        g_eval = g
    result = {
        "variant": variant, "seed": args.seed, "config": vars(args),
        "model": dataclasses.asdict(tr.mcfg), "loss": dataclasses.asdict(dataclasses.replace(tr.lcfg, g=g or 0.0)),
        "g": g, "g_source": g_source, "g_eval": g_eval, "g_reference": g_reference,
        "train_transitions": n, "warmup": warmup, "refresh_every": every,
        "resumed_from_warmup": start > 0, "steps_run": steps_run,
        "train_seconds": round(train_seconds, 1), "ms_per_step": round(train_seconds / max(steps_run, 1) * 1000, 2),
        "backend": jax.default_backend(), "jax": jax.__version__,
    }
    result.update(evaluate(fns, train, test, g_eval))
    if sched.mask is not None:
        result["support_last_refresh"] = support_report(sched, fns, train, g_eval)
        result["refreshes"] = refreshes
    final = sr.SupportSchedule(0, 1, beta=args.beta, k=args.k, use_control=args.support == "zu", u_scale=args.u_scale)
    final.refresh(args.steps, tr.encode_mu(train.image[train.rows]), u_train)
    result["support_final"] = support_report(final, fns, train, g_eval)
    result["eval_seconds"] = round(time.time() - t0, 1)

    if args.export:
        from export import check, export
        t0 = time.time()
        enc, dyn = encode_fn(tr.model, tr.params), dynamics_fn(tr.model, tr.params)
        export(args.export, enc, dyn, args.dz, f"dubins-{variant}-seed{args.seed}")
        r = test.rows[:: max(1, len(test.rows) // 256)]
        result["export"] = {"dir": os.path.relpath(args.export, os.path.dirname(os.path.dirname(HERE))),
                            **check(args.export, enc, dyn, test.image[r], test.u[r]),
                            "seconds": round(time.time() - t0, 1)}
        print(f"  exported {args.export}: onnxruntime vs JAX max abs diff {result['export']['max_abs_diff']}",
              flush=True)
    result["total_seconds"] = round(time.time() - t_start, 1)
    write_run(out_json, result, f", latent var {result['latent_scale']['mean_var']:.3g}, g {g}")
    return result


if __name__ == "__main__":
    main()
