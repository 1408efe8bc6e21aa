"""Support-conditioned control-sensitivity regularization, as pure functions.

This is the regularizer of "sensitivity shaping" (the paper under
shared/paper, Section "Method" and Algorithm 1), packaged so that it drops into
any JAX training loop. A world model whose dynamics barely react to the control
maps an undemonstrated control to a successor that looks like a demonstrated
one, and every support-based OOD surrogate then misses it. The regularizer keeps
the control Jacobian of the dynamics from vanishing where the training data
constrain the model:

    L_reg = E_{(z_t, u_t) in D_bar} [ max(0, g - ||J_u F(z_t, u_t)||_F^2) ]
    L     = L_dyn + lambda_reg * L_reg

- ``F(z, u)`` is the (mean) latent dynamics; ``J_u F = dF/du`` is its
  [Dz x Du] control Jacobian. For an isotropic control perturbation du,
  E||J_u F du||^2 = (E||du||^2 / Du) ||J_u F||_F^2 to first order, so the
  squared Frobenius norm is the average squared latent response per unit of
  squared control perturbation.
- ``D_bar`` is the high-support set: the ``beta`` fraction of training samples
  with the smallest mean distance to their ``k`` nearest neighbours in latent
  space (optionally in (z, u) space). Because the encoder moves during
  training, the set is recomputed from freshly encoded latents every so often,
  after a warm-up that lets the representation settle (Algorithm 1).
- ``g`` is the margin on the SQUARED norm. Its units are (latent units)^2 per
  (control unit)^2, so a value such as the paper's g = 8 only means something
  when the latent has a fixed scale (a DreamerV3 RSSM: bounded/normalized
  deterministic state and one-hot stochastic state) and the controls have a
  fixed normalization (e.g. [-1, 1]). If the latent's scale is free, the model
  can meet the margin by inflating the latent instead of by becoming
  control-sensitive; fix the scale, or choose g relative to the latent's
  spread.

Paper settings (Dubins, appendix): beta = 0.3, g = 8, lambda_reg = 0.4, k = 20
(Euclidean), 5 Hutchinson probes per sample, regularization switched on after
100k of 200k steps, high-support set refreshed every 10k steps.

Use in a training loop (``dyn(params, z, u) -> z_next`` batched)::

    import functools, sensitivity_reg as sr

    sched = sr.SupportSchedule(warmup=100_000, every=10_000, beta=0.3, k=20)

    def loss_fn(params, batch, w, key, lam):
        dynamics = functools.partial(dyn, params)
        z = encode(params, batch["obs"])
        l_dyn = dynamics_loss(params, batch)
        l_reg = sr.regularizer_loss(dynamics, z, batch["u"], w, 8.0, probes=5, key=key)
        return l_dyn + lam * l_reg

    for step in range(total):
        if sched.due(step):
            sched.refresh(step, encode_all(params), u_train)  # [N, Dz], [N, Du]
        idx = rng.choice(N, B)
        w = sched.batch_mask(idx)        # float32 [B]; zeros before the first refresh
        lam = 0.4 if sched.active(step) else 0.0
        grads = jax.grad(loss_fn)(params, batch_at(idx), w, next_key(), lam)

The regularizer is applied to the high-support samples that fall in each
minibatch (``mask``/``batch_mask``); to draw a dedicated minibatch from the set
instead, sample from ``SupportSchedule.indices()`` and pass ``mask=None``.
"""

import math

import jax
import jax.numpy as jnp
import numpy as np

__all__ = [
    "control_jacobian_sqnorm",
    "knn_distance",
    "select_high_support",
    "support_features",
    "hinge",
    "regularizer_loss",
    "SupportSchedule",
]


# --------------------------------------------------------------------------- #
# Control Jacobian norm
# --------------------------------------------------------------------------- #

def _per_sample_sqnorm(tree, batch):
    """Sum of squares of every leaf of `tree` over all axes but the first -> [B]."""
    leaves = jax.tree_util.tree_leaves(tree)
    total = jnp.zeros((batch,), dtype=jnp.result_type(*[leaf.dtype for leaf in leaves]))
    for leaf in leaves:
        total = total + jnp.sum(jnp.reshape(leaf, (batch, -1)) ** 2, axis=1)
    return total


def control_jacobian_sqnorm(dynamics, z, u, *, probes=None, key=None, probe_dist="gaussian"):
    """Per-sample squared Frobenius norm ||J_u F(z, u)||_F^2 -> [B].

    `dynamics(z, u) -> z_next` is batched and must treat the rows of the batch
    independently (no batch norm, no cross-sample attention), so that the JVP
    of the batched function along a tangent V[B, Du] is the per-sample
    J_u F(z_b, u_b) v_b. Its output may be one array [B, Dz] or a pytree of
    arrays with batch axis first (e.g. an RSSM's (deter, stoch)); the norm sums
    over all of them. `z` is passed through untouched (any pytree), `u` is
    [B, Du]. The forward pass runs once (`jax.linearize`); each direction costs
    one JVP.

    - `probes` None or >= Du: exact, sum_j ||J e_j||^2 over the Du control basis
      vectors (Du JVPs, no randomness). This is never more expensive than the
      Hutchinson estimate with that many probes, so for low-dimensional controls
      (the paper's 5 probes with Du <= 5) the exact norm is used.
    - `probes` = P < Du: Hutchinson, (1/P) sum_p ||J v_p||^2 with v_p drawn
      independently per sample and per probe from N(0, I) (`probe_dist`
      "gaussian", the paper's choice) or uniform {-1, +1}^Du ("rademacher",
      lower variance). Unbiased; `key` (a jax PRNG key) is required. Note the
      hinge is convex, so the mean hinge of a noisy estimate is >= the hinge of
      the exact norm: near the margin the loss stays positive a little past g.

    The result is differentiable w.r.t. whatever `dynamics` closes over (its
    parameters) and w.r.t. `z`; wrap with `jax.jit` freely (`probes` and
    `probe_dist` must be static Python values).
    """
    u = jnp.asarray(u)
    if u.ndim != 2:
        raise ValueError(f"u must be [B, Du], got shape {u.shape}")
    if not jnp.issubdtype(u.dtype, jnp.floating):
        raise ValueError(f"u must be floating point to differentiate along it, got {u.dtype}")
    batch, du = u.shape
    if probes is not None and (not isinstance(probes, (int, np.integer)) or probes < 1):
        raise ValueError(f"probes must be None or a positive int, got {probes!r}")

    _, jvp = jax.linearize(lambda uu: dynamics(z, uu), u)

    if probes is None or probes >= du:
        # Basis tangents: tangents[j] = e_j for every sample.
        tangents = jnp.broadcast_to(jnp.eye(du, dtype=u.dtype)[:, None, :], (du, batch, du))
        return jnp.sum(jax.vmap(lambda v: _per_sample_sqnorm(jvp(v), batch))(tangents), axis=0)

    if key is None:
        raise ValueError(f"Hutchinson estimation (probes={probes} < Du={du}) needs a PRNG key")
    shape = (int(probes), batch, du)
    if probe_dist == "gaussian":
        tangents = jax.random.normal(key, shape, dtype=u.dtype)
    elif probe_dist == "rademacher":
        tangents = jax.random.rademacher(key, shape, dtype=u.dtype)
    else:
        raise ValueError(f"probe_dist must be 'gaussian' or 'rademacher', got {probe_dist!r}")
    return jnp.mean(jax.vmap(lambda v: _per_sample_sqnorm(jvp(v), batch))(tangents), axis=0)


def hinge(sqnorm, g, mask=None):
    """Mean over the masked samples of max(0, g - sqnorm) -> scalar.

    `sqnorm` [B] is ||J_u F||_F^2 per sample; `g` the margin in the same units
    (latent units squared per control unit squared; see the module docstring).
    `mask` [B] is a boolean selection or nonnegative float weights (e.g.
    `SupportSchedule.batch_mask`); the result is sum(w * h) / sum(w), and 0 when
    the mask selects nothing. `mask` None means every sample.
    """
    sqnorm = jnp.asarray(sqnorm)
    h = jnp.maximum(0.0, g - sqnorm)
    if mask is None:
        return jnp.mean(h)
    w = jnp.asarray(mask).astype(h.dtype)
    den = jnp.sum(w)
    safe = jnp.where(den > 0, den, 1.0)
    return jnp.where(den > 0, jnp.sum(w * h) / safe, jnp.zeros((), h.dtype))


def regularizer_loss(dynamics, z, u, mask, g, *, probes=None, key=None, probe_dist="gaussian"):
    """L_reg = hinge(control_jacobian_sqnorm(dynamics, z, u), g, mask) (Eq. 3).

    Add it to the dynamics loss as `L_dyn + lambda_reg * L_reg`. If `z` comes
    from the encoder inside the loss, the gradient also reaches the encoder (as
    in the paper, where z_t ~ phi(.|o_t)); pass `jax.lax.stop_gradient(z)` to
    shape only the dynamics.
    """
    return hinge(control_jacobian_sqnorm(dynamics, z, u, probes=probes, key=key, probe_dist=probe_dist), g, mask)


# --------------------------------------------------------------------------- #
# Support estimation (kNN in latent space)
# --------------------------------------------------------------------------- #

def _as_rows(features, name="features"):
    x = np.asarray(features)
    if x.ndim == 1:
        x = x[:, None]
    if x.ndim != 2:
        raise ValueError(f"{name} must be [N, D], got shape {x.shape}")
    if not np.issubdtype(x.dtype, np.number):
        raise ValueError(f"{name} must be numeric, got {x.dtype}")
    if not np.all(np.isfinite(x)):
        raise ValueError(f"{name} contains NaN or inf")
    return x


def knn_distance(features, k=20, *, chunk=4096, backend="numpy"):
    """Mean Euclidean distance from each row to its k nearest OTHER rows -> float64 [N].

    This is the kNN support score of the paper's appendix (Psi^kNN), evaluated
    on the training set itself: small = densely supported. The row itself is
    excluded by index, so duplicate rows are genuine neighbours at distance 0
    (a point repeated k+1 times scores 0). Which of several equidistant
    neighbours is picked does not change the mean.

    Work is done in blocks of `chunk` x `chunk` pairs, never N x N: neighbours
    are ranked with the expansion |a|^2 + |b|^2 - 2ab on mean-centred
    features, and the k selected distances are then recomputed exactly as
    |a - b| in float64. Cost is O(N^2 D).

    - backend "numpy" (default): ranking in float64; peak memory a few float64
      blocks (about 0.5 GB at the default chunk). N = 50k, D = 16 takes about
      a minute on two busy CPU cores: fine for a refresh every 10k steps.
    - backend "jax": ranking in the default jax float type (float32 unless x64
      is on) on jax's default device, jitted; for a GPU training box (the paper
      used FAISS on a GPU). Float32 ranking can swap near-equidistant
      neighbours, changing a mean by about float32 precision times the
      feature scale; the reported distances are still exact float64.
    """
    x = _as_rows(features)
    n = x.shape[0]
    k = int(k)
    chunk = int(chunk)
    if k < 1 or k > n - 1:
        raise ValueError(f"k must be in [1, N-1] = [1, {n - 1}], got {k}")
    if chunk < 1:
        raise ValueError(f"chunk must be >= 1, got {chunk}")
    mean = x.mean(axis=0, dtype=np.float64)
    if backend == "numpy":
        nbr = _knn_indices_numpy(x, mean, k, chunk)
    elif backend == "jax":
        nbr = _knn_indices_jax(x, mean, k, chunk)
    else:
        raise ValueError(f"backend must be 'numpy' or 'jax', got {backend!r}")
    out = np.empty(n, dtype=np.float64)
    for a in range(0, n, chunk):  # exact float64 distances to the chosen neighbours
        b = min(a + chunk, n)
        q = x[a:b].astype(np.float64) - mean
        acc = np.zeros(b - a, dtype=np.float64)
        for j in range(k):
            diff = q - (x[nbr[a:b, j]].astype(np.float64) - mean)
            acc += np.sqrt(np.einsum("ij,ij->i", diff, diff))
        out[a:b] = acc / k
    return out


def _knn_indices_numpy(x, mean, k, chunk):
    """[N, k] indices of each row's k nearest other rows, float64 blocks."""
    n = x.shape[0]

    def rows(a, b):
        return x[a:b].astype(np.float64) - mean

    sq = np.empty(n, dtype=np.float64)
    for a in range(0, n, chunk):
        blk = rows(a, min(a + chunk, n))
        sq[a:a + blk.shape[0]] = np.einsum("ij,ij->i", blk, blk)

    nbr = np.empty((n, k), dtype=np.int64)
    for q0 in range(0, n, chunk):
        q1 = min(q0 + chunk, n)
        q = rows(q0, q1)
        # Running k best per query row, scored by s = |r|^2 - 2 q.r, which is
        # |q - r|^2 - |q|^2: the same order along a row, one pass cheaper.
        best_s = np.full((q1 - q0, k), np.inf)
        best_i = np.full((q1 - q0, k), -1, dtype=np.int64)
        for r0 in range(0, n, chunk):
            r1 = min(r0 + chunk, n)
            blk = q @ (-2.0 * rows(r0, r1)).T
            blk += sq[None, r0:r1]
            lo, hi = max(q0, r0), min(q1, r1)
            if lo < hi:  # the block holds some rows' own entries
                own = np.arange(lo, hi)
                blk[own - q0, own - r0] = np.inf
            best_s, best_i = _merge_block(best_s, best_i, blk, r0)
        nbr[q0:q1] = best_i
    return nbr


def _knn_indices_jax(x, mean, k, chunk):
    """Same as `_knn_indices_numpy`, jitted with lax.top_k over padded blocks."""
    n, dim = x.shape
    chunk = min(chunk, n)
    n_blocks = -(-n // chunk)
    pad = n_blocks * chunk - n
    xc = jnp.asarray(np.pad(x.astype(np.float64) - mean, ((0, pad), (0, 0))), dtype=jnp.result_type(float))
    sq = jnp.sum(xc * xc, axis=1)
    sq = jnp.where(jnp.arange(n + pad) < n, sq, jnp.inf)  # padding rows never win
    starts = jnp.arange(n_blocks) * chunk

    @jax.jit
    def query_block(q0):
        q = jax.lax.dynamic_slice_in_dim(xc, q0, chunk)
        qi = q0 + jnp.arange(chunk)

        def step(carry, r0):
            best_s, best_i = carry
            r = jax.lax.dynamic_slice_in_dim(xc, r0, chunk)
            ri = (r0 + jnp.arange(chunk)).astype(jnp.int32)
            s = jax.lax.dynamic_slice_in_dim(sq, r0, chunk)[None, :] - 2.0 * (q @ r.T)
            s = jnp.where(qi[:, None] == ri[None, :], jnp.inf, s)
            all_s = jnp.concatenate([best_s, s], axis=1)
            all_i = jnp.concatenate([best_i, jnp.broadcast_to(ri, s.shape)], axis=1)
            neg, pos = jax.lax.top_k(-all_s, k)
            return (-neg, jnp.take_along_axis(all_i, pos, axis=1)), None

        init = (jnp.full((chunk, k), jnp.inf, xc.dtype), jnp.zeros((chunk, k), jnp.int32))
        (_, best_i), _ = jax.lax.scan(step, init, starts)
        return best_i

    nbr = np.concatenate([np.asarray(query_block(q0)) for q0 in starts])[:n]
    return nbr.astype(np.int64)


def _merge_block(best_s, best_i, blk, offset):
    """Merge a [c, r] block of scores (columns offset..offset+r) into the running k best."""
    c, k = best_s.shape
    hits = blk < best_s.max(axis=1)[:, None]  # only entries that beat a row's current k-th best
    n_hits = int(np.count_nonzero(hits))
    if n_hits == 0:
        return best_s, best_i
    if n_hits > 4 * c * k:
        # Dense: the first blocks, or data ordered so that later blocks keep winning.
        kk = min(k, blk.shape[1])
        cand = np.argpartition(blk, kk - 1, axis=1)[:, :kk] if kk < blk.shape[1] else \
            np.broadcast_to(np.arange(blk.shape[1]), blk.shape)
        all_s = np.concatenate([best_s, np.take_along_axis(blk, cand, axis=1)], axis=1)
        all_i = np.concatenate([best_i, cand + offset], axis=1)
        keep = np.argpartition(all_s, k - 1, axis=1)[:, :k]
        return np.take_along_axis(all_s, keep, axis=1), np.take_along_axis(all_i, keep, axis=1)
    # Sparse: sort the few winners together with the current best, row by row.
    hr, hc = np.nonzero(hits)
    row = np.concatenate([np.repeat(np.arange(c), k), hr])
    val = np.concatenate([best_s.ravel(), blk[hr, hc]])
    idx = np.concatenate([best_i.ravel(), hc + offset])
    order = np.lexsort((val, row))
    counts = k + np.bincount(hr, minlength=c)
    starts = np.concatenate([[0], np.cumsum(counts)[:-1]])
    take = order[starts[:, None] + np.arange(k)]
    return val[take], idx[take]


def _n_selected(n, beta):
    if not (0.0 < beta <= 1.0):
        raise ValueError(f"beta must be in (0, 1], got {beta}")
    return min(n, max(1, int(math.floor(beta * n + 0.5))))


def select_high_support(features, beta=0.3, k=20, *, chunk=4096, backend="numpy"):
    """Boolean mask [N] of the high-support set D_bar.

    The round(beta * N) rows (half rounds up; at least 1) with the smallest
    `knn_distance(features, k)`. Exactly that many rows are selected; ties at
    the boundary go to the lower row index.
    """
    x = _as_rows(features)
    n_sel = _n_selected(x.shape[0], float(beta))
    dist = knn_distance(x, k, chunk=chunk, backend=backend)
    mask = np.zeros(x.shape[0], dtype=bool)
    mask[np.argsort(dist, kind="stable")[:n_sel]] = True
    return mask


def support_features(z, u=None, *, u_scale=1.0):
    """The space support is ranked in: z [N, Dz], or [z, u_scale * u] [N, Dz + Du].

    The paper ranks in latent space; ranking in (z, u) makes a state with
    scattered demonstrated controls count as less supported than one with a
    consistent control. `u_scale` weighs control units against latent units in
    the Euclidean metric.
    """
    z = _as_rows(z, "z")
    if u is None:
        return z
    u = _as_rows(u, "u")
    if u.shape[0] != z.shape[0]:
        raise ValueError(f"z has {z.shape[0]} rows but u has {u.shape[0]}")
    dtype = np.result_type(z.dtype, u.dtype, np.float32)
    return np.concatenate([z.astype(dtype), (float(u_scale) * u).astype(dtype)], axis=1)


# --------------------------------------------------------------------------- #
# Algorithm 1 bookkeeping
# --------------------------------------------------------------------------- #

class SupportSchedule:
    """When to regularize and on which training samples (Algorithm 1).

    For a training loop over a fixed training set of N samples:

    - `active(step)`: step >= warmup; before that, train on L_dyn only (the
      paper: 100k of 200k steps) so the encoder settles before kNN ranking.
    - `due(step)`: active and (no set yet, or `every` steps since the last
      refresh). With `warmup` a multiple of `every`, refreshes land on the
      paper's `n mod N_update == 0` grid; unlike the pseudo-code's literal
      `n > N_start`, the first set is built at the warm-up step itself, so
      regularization never runs without a set.
    - `refresh(step, z_all, u_all=None)`: rank the N freshly encoded latents
      (with `use_control`, in (z, u_scale * u) space) and keep the beta fraction
      with the smallest k-NN distance.
    - `batch_mask(indices)`: float32 weights [B] for a minibatch given its
      sample indices into the training set (zeros before the first refresh),
      for `hinge`/`regularizer_loss`.
    - `stats(labels)`: where the set lands, e.g. {"near_obstacle": ..., "expert":
      ...} -> per label the fraction inside the set vs the base rate.
    """

    def __init__(self, warmup, every, beta=0.3, k=20, use_control=False, u_scale=1.0, *, chunk=4096,
                 backend="numpy"):
        if int(warmup) != warmup or warmup < 0:
            raise ValueError(f"warmup must be a nonnegative int, got {warmup!r}")
        if int(every) != every or every < 1:
            raise ValueError(f"every must be a positive int, got {every!r}")
        if not (0.0 < float(beta) <= 1.0):
            raise ValueError(f"beta must be in (0, 1], got {beta!r}")
        if int(k) != k or k < 1:
            raise ValueError(f"k must be a positive int, got {k!r}")
        if not (math.isfinite(float(u_scale)) and float(u_scale) > 0):
            raise ValueError(f"u_scale must be positive and finite, got {u_scale!r}")
        self.warmup = int(warmup)
        self.every = int(every)
        self.beta = float(beta)
        self.k = int(k)
        self.use_control = bool(use_control)
        self.u_scale = float(u_scale)
        self.chunk = int(chunk)
        if backend not in ("numpy", "jax"):
            raise ValueError(f"backend must be 'numpy' or 'jax', got {backend!r}")
        self.backend = backend  # knn_distance's backend: "numpy", or "jax" on a GPU box
        self._mask = None
        self.distances = None  # float64 [N] kNN distances at the last refresh
        self.last_refresh = None  # step of the last refresh

    def active(self, step):
        return step >= self.warmup

    def due(self, step):
        if not self.active(step):
            return False
        return self._mask is None or step - self.last_refresh >= self.every

    def refresh(self, step, z_all, u_all=None):
        """Recompute the high-support mask over the N training samples; returns it."""
        if self.use_control and u_all is None:
            raise ValueError("this schedule ranks in (z, u) space (use_control=True): pass u_all")
        feats = support_features(z_all, u_all if self.use_control else None, u_scale=self.u_scale)
        n = feats.shape[0]
        if self._mask is not None and n != self._mask.shape[0]:
            raise ValueError(f"the training set had {self._mask.shape[0]} samples, now {n}: "
                             "the schedule is for a fixed training set")
        dist = knn_distance(feats, self.k, chunk=self.chunk, backend=self.backend)
        mask = np.zeros(n, dtype=bool)
        mask[np.argsort(dist, kind="stable")[:_n_selected(n, self.beta)]] = True
        self._mask, self.distances, self.last_refresh = mask, dist, step
        return mask

    @property
    def mask(self):
        """np bool [N] of the current high-support set, or None before the first refresh."""
        return self._mask

    def indices(self):
        """Sample indices of the current high-support set (empty before the first refresh)."""
        return np.zeros(0, dtype=np.int64) if self._mask is None else np.flatnonzero(self._mask)

    def batch_mask(self, indices):
        """float32 [B] weights (1 = in the high-support set) for a minibatch's sample indices."""
        idx = np.asarray(indices)
        if idx.ndim != 1 or not np.issubdtype(idx.dtype, np.integer):
            raise ValueError(f"indices must be a 1-D integer array, got {idx.dtype} {idx.shape}")
        if self._mask is None:
            return np.zeros(idx.shape[0], dtype=np.float32)
        if idx.size and (idx.min() < 0 or idx.max() >= self._mask.shape[0]):
            raise IndexError(f"indices must be in [0, {self._mask.shape[0]})")
        return self._mask[idx].astype(np.float32)

    def stats(self, labels):
        """{name: {"in_set", "base", "lift"}} for boolean labels [N].

        "in_set" is the fraction of the high-support set carrying the label,
        "base" the fraction over all N samples, "lift" their ratio (nan when
        base is 0).
        """
        if self._mask is None:
            raise RuntimeError("no high-support set yet: call refresh() first")
        n = self._mask.shape[0]
        out = {}
        for name, lab in labels.items():
            lab = np.asarray(lab)
            if lab.shape != (n,):
                raise ValueError(f"label {name!r} has shape {lab.shape}, expected ({n},)")
            if lab.dtype != bool:
                if not np.all((lab == 0) | (lab == 1)):
                    raise ValueError(f"label {name!r} is not boolean (values other than 0/1)")
                lab = lab.astype(bool)
            in_set = float(lab[self._mask].mean())
            base = float(lab.mean())
            out[name] = {"in_set": in_set, "base": base, "lift": in_set / base if base > 0 else float("nan")}
        return out
