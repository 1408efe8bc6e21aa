"""Tests for models/sensitivity_reg.py: oracles, statistics and bookkeeping.

Run: deps/pyenv/bin/python -m pytest -q models/tests
"""

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import sensitivity_reg as sr


# Eager JAX compiles op by op, which is slow on a loaded CPU; most tests go
# through jit (the dynamics is a static argument, hashed by identity).
sqnorm_jit = jax.jit(sr.control_jacobian_sqnorm, static_argnums=0, static_argnames=("probes", "probe_dist"))


# --------------------------------------------------------------------------- #
# models
# --------------------------------------------------------------------------- #

def linear_dynamics(A, B, z, u):
    return z @ A.T + u @ B.T


def nonlinear(xp, p, z, u):
    """Couples z and u nonlinearly; written against `xp` (numpy or jax.numpy)."""
    return xp.tanh(z @ p["W"] + u @ p["V"] + p["b"]) + 0.5 * xp.sin(u @ p["C"]) * (z @ p["E"])


def nonlinear_params(rng, dz, du):
    return {
        "W": rng.normal(size=(dz, dz)) / np.sqrt(dz),
        "V": rng.normal(size=(du, dz)),
        "b": rng.normal(size=(dz,)) * 0.1,
        "C": rng.normal(size=(du, dz)),
        "E": rng.normal(size=(dz, dz)) / np.sqrt(dz),
    }


def mlp_init(key, dz, du, hidden=16, scale=0.1):
    k1, k2 = jax.random.split(key)
    return {
        "W1": jax.random.normal(k1, (dz + du, hidden)) * scale,
        "b1": jnp.zeros(hidden),
        "W2": jax.random.normal(k2, (hidden, dz)) * scale,
    }


def mlp_dynamics(params, z, u):
    h = jnp.tanh(jnp.concatenate([z, u], axis=1) @ params["W1"] + params["b1"])
    return z + h @ params["W2"]


def fd_sqnorm(f, z, u, h=1e-5):
    """||J_u f||_F^2 per sample by central differences, float64 numpy."""
    total = np.zeros(z.shape[0])
    for j in range(u.shape[1]):
        e = np.zeros(u.shape[1])
        e[j] = h
        col = (f(z, u + e) - f(z, u - e)) / (2 * h)
        total += np.sum(col ** 2, axis=1)
    return total


def brute_knn(x, k):
    x = np.asarray(x, dtype=np.float64)
    d = np.linalg.norm(x[:, None, :] - x[None, :, :], axis=-1)
    np.fill_diagonal(d, np.inf)
    return np.sort(d, axis=1)[:, :k].mean(axis=1)


# --------------------------------------------------------------------------- #
# control_jacobian_sqnorm
# --------------------------------------------------------------------------- #

@pytest.mark.parametrize("du", [1, 2, 5])
def test_exact_norm_linear_equals_frobenius_of_B(du):
    rng = np.random.default_rng(du)
    dz, n = 4, 7
    A = jnp.asarray(rng.normal(size=(dz, dz)), jnp.float32)
    B = jnp.asarray(rng.normal(size=(dz, du)), jnp.float32)
    z = jnp.asarray(rng.normal(size=(n, dz)), jnp.float32)
    u = jnp.asarray(rng.normal(size=(n, du)), jnp.float32)
    expected = float(np.sum(np.asarray(B, np.float64) ** 2))
    dyn = functools.partial(linear_dynamics, A, B)
    for probes in (None, du, du + 3):  # probes >= Du is exact too, and needs no key
        s = np.asarray(sqnorm_jit(dyn, z, u, probes=probes))
        assert s.shape == (n,)
        np.testing.assert_allclose(s, expected, rtol=1e-5)


def test_exact_norm_nonlinear_against_finite_differences():
    rng = np.random.default_rng(0)
    dz, du, n = 5, 3, 11
    p = nonlinear_params(rng, dz, du)
    z = rng.normal(size=(n, dz))
    u = rng.normal(size=(n, du))
    oracle = fd_sqnorm(functools.partial(nonlinear, np, p), z, u)
    pj = {name: jnp.asarray(v, jnp.float32) for name, v in p.items()}
    s = sqnorm_jit(functools.partial(nonlinear, jnp, pj), jnp.asarray(z, jnp.float32), jnp.asarray(u, jnp.float32))
    assert np.all(oracle > 0.1)  # the model is genuinely control-sensitive here
    assert np.ptp(oracle) > 0.1  # and the norm varies across samples
    np.testing.assert_allclose(np.asarray(s), oracle, rtol=1e-4)


def test_pytree_output_sums_all_leaves():
    rng = np.random.default_rng(1)
    dz, du, n = 3, 2, 4
    A = jnp.asarray(rng.normal(size=(dz, dz)), jnp.float32)
    B1 = jnp.asarray(rng.normal(size=(dz, du)), jnp.float32)
    B2 = jnp.asarray(rng.normal(size=(4, du)), jnp.float32)

    def dyn(z, u):  # an RSSM-like (deter [B, Dz], stoch [B, 2, 2]) successor
        return z @ A.T + u @ B1.T, jnp.reshape(u @ B2.T, (-1, 2, 2))

    z = jnp.asarray(rng.normal(size=(n, dz)), jnp.float32)
    u = jnp.asarray(rng.normal(size=(n, du)), jnp.float32)
    expected = float(np.sum(np.asarray(B1) ** 2) + np.sum(np.asarray(B2) ** 2))
    np.testing.assert_allclose(np.asarray(sqnorm_jit(dyn, z, u)), expected, rtol=1e-5)


def _hutchinson_draws(dyn, z, u, probes, keys, probe_dist):
    est = jax.jit(lambda z, u, key: sr.control_jacobian_sqnorm(dyn, z, u, probes=probes, key=key,
                                                               probe_dist=probe_dist))
    return np.concatenate([np.asarray(est(z, u, k), np.float64) for k in keys])


@pytest.mark.parametrize("probe_dist", ["gaussian", "rademacher"])
def test_hutchinson_unbiased_and_error_shrinks_with_probes(probe_dist):
    rng = np.random.default_rng(2)
    dz, du, n = 5, 6, 2000
    B = rng.normal(size=(dz, du))
    dyn = functools.partial(linear_dynamics, jnp.eye(dz), jnp.asarray(B, jnp.float32))
    # The Jacobian is the same for every sample, so each sample's estimate is an
    # independent draw (probes are independent per sample), over 10 keys.
    z = jnp.asarray(rng.normal(size=(n, dz)), jnp.float32)
    u = jnp.asarray(rng.normal(size=(n, du)), jnp.float32)
    keys = jax.random.split(jax.random.PRNGKey(0), 10)
    exact = float(np.sum(B ** 2))
    M = B.T @ B
    var1 = 2 * np.sum(M ** 2) if probe_dist == "gaussian" else 2 * (np.sum(M ** 2) - np.sum(np.diag(M) ** 2))

    rmse = {}
    for probes in (1, 4):
        draws = _hutchinson_draws(dyn, z, u, probes, keys, probe_dist)
        assert draws.shape == (10 * n,)
        se = draws.std(ddof=1) / np.sqrt(draws.size)
        assert abs(draws.mean() - exact) < 4 * se, (probes, draws.mean(), exact, se)
        # The variance of the P-probe mean is var1 / P.
        np.testing.assert_allclose(draws.var(ddof=1), var1 / probes, rtol=0.15)
        rmse[probes] = np.sqrt(np.mean((draws - exact) ** 2))
    assert rmse[4] < rmse[1] / 1.6  # ~ 1 / sqrt(4)


def test_hutchinson_needs_key_and_valid_arguments():
    dyn = functools.partial(linear_dynamics, jnp.eye(2), jnp.ones((2, 3)))
    z, u = jnp.zeros((4, 2)), jnp.zeros((4, 3))
    with pytest.raises(ValueError, match="key"):
        sr.control_jacobian_sqnorm(dyn, z, u, probes=2)
    with pytest.raises(ValueError, match="probes"):
        sr.control_jacobian_sqnorm(dyn, z, u, probes=0)
    with pytest.raises(ValueError, match="probe_dist"):
        sr.control_jacobian_sqnorm(dyn, z, u, probes=2, key=jax.random.PRNGKey(0), probe_dist="uniform")
    with pytest.raises(ValueError, match="Du"):
        sr.control_jacobian_sqnorm(dyn, z, jnp.zeros(4))
    # different keys give different estimates; the same key the same estimate
    k0, k1 = jax.random.PRNGKey(0), jax.random.PRNGKey(1)
    a = sr.control_jacobian_sqnorm(dyn, z, u, probes=2, key=k0)
    b = sr.control_jacobian_sqnorm(dyn, z, u, probes=2, key=k0)
    c = sr.control_jacobian_sqnorm(dyn, z, u, probes=2, key=k1)
    np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    assert not np.allclose(np.asarray(a), np.asarray(c))


def test_jit_compatible():
    dz, du, n = 3, 4, 6
    params = mlp_init(jax.random.PRNGKey(0), dz, du)
    z = jax.random.normal(jax.random.PRNGKey(1), (n, dz))
    u = jax.random.normal(jax.random.PRNGKey(2), (n, du))
    mask = jnp.asarray([1, 0, 1, 1, 0, 1], jnp.float32)

    def loss(p, z, u, mask, key):
        return sr.regularizer_loss(functools.partial(mlp_dynamics, p), z, u, mask, 8.0, probes=2, key=key)

    key = jax.random.PRNGKey(3)
    eager = loss(params, z, u, mask, key)
    jitted = jax.jit(loss)(params, z, u, mask, key)
    np.testing.assert_allclose(float(jitted), float(eager), rtol=1e-5)
    g = jax.jit(jax.grad(loss))(params, z, u, mask, key)
    assert all(np.all(np.isfinite(np.asarray(leaf))) for leaf in jax.tree_util.tree_leaves(g))


# --------------------------------------------------------------------------- #
# regularizer_loss gradients
# --------------------------------------------------------------------------- #

def _setup_mlp(n=8, dz=3, du=2):
    params = mlp_init(jax.random.PRNGKey(0), dz, du)
    z = jax.random.normal(jax.random.PRNGKey(1), (n, dz))
    u = jax.random.normal(jax.random.PRNGKey(2), (n, du))
    return params, z, u


def _grad_leaves(params, z, u, mask, g, **kw):
    @jax.jit
    def loss(p):
        return sr.regularizer_loss(functools.partial(mlp_dynamics, p), z, u, mask, g, **kw)

    grad = jax.jit(jax.grad(loss))
    return loss, grad, [np.asarray(leaf) for leaf in jax.tree_util.tree_leaves(grad(params))]


@pytest.mark.parametrize("kw", [{}, {"probes": 1, "key": jax.random.PRNGKey(7)}])
def test_gradients_nonzero_below_margin_and_descend(kw):
    params, z, u = _setup_mlp()
    s = np.asarray(sqnorm_jit(functools.partial(mlp_dynamics, params), z, u, **kw))
    assert np.all(s < 8.0)  # small weights: every sample below the paper's margin
    loss, grad, grads = _grad_leaves(params, z, u, None, 8.0, **kw)
    assert all(np.all(np.isfinite(gl)) for gl in grads)
    assert sum(float(np.sum(gl ** 2)) for gl in grads) > 1e-6
    # a small gradient step lowers L_reg, i.e. raises the control sensitivity
    step = jax.tree_util.tree_map(lambda p, g: p - 1e-2 * g, params, grad(params))
    assert float(loss(step)) < float(loss(params))


def test_gradient_matches_finite_difference():
    with jax.enable_x64(True):
        params, z, u = _setup_mlp()
        params = jax.tree_util.tree_map(lambda a: jnp.asarray(a, jnp.float64), params)
        z, u = jnp.asarray(z, jnp.float64), jnp.asarray(u, jnp.float64)
        mask = jnp.asarray([1, 1, 0, 1, 0, 1, 1, 0], jnp.float64)
        loss, grad_fn, _ = _grad_leaves(params, z, u, mask, 8.0)
        grad = grad_fn(params)
        rng = np.random.default_rng(0)
        direction = jax.tree_util.tree_map(lambda a: jnp.asarray(rng.normal(size=a.shape)), params)
        h = 1e-5
        plus = jax.tree_util.tree_map(lambda p, d: p + h * d, params, direction)
        minus = jax.tree_util.tree_map(lambda p, d: p - h * d, params, direction)
        fd = (float(loss(plus)) - float(loss(minus))) / (2 * h)
        analytic = sum(float(jnp.sum(g * d)) for g, d in
                       zip(jax.tree_util.tree_leaves(grad), jax.tree_util.tree_leaves(direction)))
        assert abs(analytic) > 1e-3
        np.testing.assert_allclose(analytic, fd, rtol=1e-5)


@pytest.mark.parametrize("kw", [{}, {"probes": 1, "key": jax.random.PRNGKey(7)}])
def test_gradients_zero_above_margin(kw):
    params, z, u = _setup_mlp()
    s = np.asarray(sqnorm_jit(functools.partial(mlp_dynamics, params), z, u, **kw))
    g = 0.5 * float(s.min())  # every sample above the margin (same key -> same probes)
    assert g > 0
    loss, _, grads = _grad_leaves(params, z, u, None, g, **kw)
    assert float(loss(params)) == 0.0
    assert all(np.all(gl == 0.0) for gl in grads)


def test_gradients_come_only_from_masked_samples():
    params, z, u = _setup_mlp()
    sel = np.array([0, 3, 4, 6])
    mask = np.zeros(z.shape[0], np.float32)
    mask[sel] = 1.0
    *_, masked = _grad_leaves(params, z, u, jnp.asarray(mask), 8.0)
    *_, subset = _grad_leaves(params, z[sel], u[sel], None, 8.0)
    for a, b in zip(masked, subset):
        np.testing.assert_allclose(a, b, rtol=1e-5, atol=1e-7)
    *_, empty = _grad_leaves(params, z, u, jnp.zeros(z.shape[0]), 8.0)
    assert all(np.all(gl == 0.0) for gl in empty)


# --------------------------------------------------------------------------- #
# hinge
# --------------------------------------------------------------------------- #

def test_hinge_hand_computed():
    s = jnp.asarray([1.0, 5.0, 9.0, 12.0])  # g - s = 7, 3, -1, -4 -> hinge 7, 3, 0, 0
    assert float(sr.hinge(s, 8.0)) == pytest.approx(2.5)
    assert float(sr.hinge(s, 8.0, jnp.asarray([True, False, True, False]))) == pytest.approx(3.5)
    assert float(sr.hinge(s, 8.0, jnp.asarray([0.0, 1.0, 1.0, 1.0]))) == pytest.approx(1.0)
    assert float(sr.hinge(s, 8.0, np.asarray([1, 1, 1, 1], np.float32))) == pytest.approx(2.5)
    # weights: (2*7 + 1*3) / 3
    assert float(sr.hinge(s, 8.0, jnp.asarray([2.0, 1.0, 0.0, 0.0]))) == pytest.approx(17.0 / 3.0)
    assert float(sr.hinge(s, 8.0, jnp.zeros(4))) == 0.0
    assert float(sr.hinge(s, 8.0, jnp.zeros(4, bool))) == 0.0
    assert float(sr.hinge(s, 0.5)) == 0.0
    # jit with an empty mask stays finite
    assert float(jax.jit(sr.hinge)(s, 8.0, jnp.zeros(4))) == 0.0


# --------------------------------------------------------------------------- #
# knn_distance / select_high_support / support_features
# --------------------------------------------------------------------------- #

@pytest.mark.parametrize("k", [1, 5, 20])
@pytest.mark.parametrize("chunk", [37, 300, 4096])
def test_knn_distance_matches_brute_force(k, chunk):
    rng = np.random.default_rng(k)
    x = rng.normal(size=(300, 3)).astype(np.float32)
    d = sr.knn_distance(x, k, chunk=chunk)
    assert d.dtype == np.float64 and d.shape == (300,)
    np.testing.assert_allclose(d, brute_knn(x, k), rtol=1e-10)


def test_knn_distance_chunk_of_one_and_k_bounds():
    rng = np.random.default_rng(3)
    x = rng.normal(size=(12, 2))
    np.testing.assert_allclose(sr.knn_distance(x, 11, chunk=1), brute_knn(x, 11), rtol=1e-10)
    np.testing.assert_allclose(sr.knn_distance(x, 3, chunk=5), brute_knn(x, 3), rtol=1e-10)
    with pytest.raises(ValueError, match="k must be"):
        sr.knn_distance(x, 12)
    with pytest.raises(ValueError, match="NaN"):
        sr.knn_distance(np.full((5, 2), np.nan), 2)


def test_knn_distance_duplicates():
    rng = np.random.default_rng(4)
    base = rng.normal(size=(40, 4))
    x = np.concatenate([base, base[:10], base[:10], base[5:8]])  # rows 5..7 appear 4 times
    x = x[rng.permutation(len(x))]
    for k in (1, 2, 3, 4, 6):
        np.testing.assert_allclose(sr.knn_distance(x, k, chunk=17), brute_knn(x, k), rtol=1e-10, atol=1e-12)
    # a row present 4 times has 3 copies at distance 0: its 3-NN distance is exactly 0
    d3 = sr.knn_distance(x, 3, chunk=17)
    quad = np.array([np.sum(np.all(x == row, axis=1)) == 4 for row in x])
    assert quad.sum() == 12 and np.all(d3[quad] == 0.0)
    np.testing.assert_array_equal(sr.knn_distance(np.ones((9, 3)), 4, chunk=2), np.zeros(9))


@pytest.mark.parametrize("k", [1, 7])
def test_knn_distance_jax_backend_matches_brute_force(k):
    rng = np.random.default_rng(10 + k)
    x = rng.normal(size=(150, 3)).astype(np.float32)
    x = np.concatenate([x, x[:5]])  # with duplicates; N = 155 is not a multiple of the chunk
    d = sr.knn_distance(x, k, chunk=37, backend="jax")
    assert d.dtype == np.float64 and d.shape == (155,)
    np.testing.assert_allclose(d, brute_knn(x, k), rtol=1e-5, atol=1e-6)
    with pytest.raises(ValueError, match="backend"):
        sr.knn_distance(x, k, backend="faiss")


def test_knn_distance_far_from_origin():
    # |x|^2 ~ 3e12 while squared distances are ~1e-6: the centring and the exact
    # recomputation keep this accurate.
    rng = np.random.default_rng(5)
    x = 1e6 + 1e-3 * rng.normal(size=(200, 3))
    np.testing.assert_allclose(sr.knn_distance(x, 5, chunk=64), brute_knn(x, 5), rtol=1e-7)


@pytest.mark.parametrize("beta", [0.1, 0.3, 0.5])
@pytest.mark.parametrize("k", [1, 20])
def test_select_high_support_matches_brute_force(beta, k):
    rng = np.random.default_rng(6)
    x = np.concatenate([rng.normal(size=(150, 2)), 3.0 * rng.normal(size=(150, 2)) + 4.0])
    mask = sr.select_high_support(x, beta, k, chunk=64)
    assert mask.dtype == bool
    n_sel = int(np.floor(beta * len(x) + 0.5))
    expected = np.zeros(len(x), bool)
    expected[np.argsort(brute_knn(x, k))[:n_sel]] = True
    np.testing.assert_array_equal(mask, expected)


def test_select_high_support_counts():
    x = np.random.default_rng(7).normal(size=(10, 2))
    assert sr.select_high_support(x, 0.3, 3).sum() == 3
    assert sr.select_high_support(x, 0.25, 3).sum() == 3  # 2.5 rounds up
    assert sr.select_high_support(x, 0.24, 3).sum() == 2
    assert sr.select_high_support(x, 0.01, 3).sum() == 1  # at least one
    assert sr.select_high_support(x, 1.0, 3).all()
    for bad in (0.0, 1.5, -0.1):
        with pytest.raises(ValueError, match="beta"):
            sr.select_high_support(x, bad, 3)


def _z_vs_zu_data():
    """Group A: tight in z, controls scattered. Group B: looser in z, one control."""
    rng = np.random.default_rng(8)
    za = 0.001 * rng.normal(size=(50, 2))
    ua = np.linspace(-1, 1, 50)[rng.permutation(50), None]
    zb = 10.0 + 0.02 * rng.normal(size=(50, 2))
    ub = np.full((50, 1), 0.5)
    return np.concatenate([za, zb]), np.concatenate([ua, ub])


def test_support_features_and_zu_ranking_differs():
    z, u = _z_vs_zu_data()
    f = sr.support_features(z, u, u_scale=10.0)
    assert f.shape == (100, 3)
    np.testing.assert_allclose(f[:, 2], 10.0 * u[:, 0])
    np.testing.assert_array_equal(sr.support_features(z), z)
    group_a = np.arange(100) < 50
    z_only = sr.select_high_support(sr.support_features(z), 0.5, 5)
    zu = sr.select_high_support(f, 0.5, 5)
    np.testing.assert_array_equal(z_only, group_a)  # ranked in z, the tight group A wins
    np.testing.assert_array_equal(zu, ~group_a)  # ranked in (z, u), the consistent group B wins
    with pytest.raises(ValueError, match="rows"):
        sr.support_features(z, u[:10])


# --------------------------------------------------------------------------- #
# SupportSchedule
# --------------------------------------------------------------------------- #

def _stats_data():
    # 3 points packed near the origin, 7 far apart on a line: with beta = 0.3 and
    # k = 2 the high-support set is exactly rows 0, 1, 2.
    z = np.array([[0.0, 0.0], [0.01, 0.0], [0.0, 0.01]] + [[10.0 * i, 0.0] for i in range(1, 8)])
    return z


def test_schedule_timing():
    s = sr.SupportSchedule(warmup=100, every=10, beta=0.3, k=2)
    z = _stats_data()
    assert s.mask is None and s.last_refresh is None
    for step in (0, 50, 99):
        assert not s.active(step) and not s.due(step)
    assert s.active(100) and s.due(100)
    np.testing.assert_array_equal(s.batch_mask(np.array([0, 1, 5])), np.zeros(3, np.float32))
    assert s.batch_mask(np.array([0, 1, 5])).dtype == np.float32
    s.refresh(100, z)
    assert s.last_refresh == 100
    for step in (100, 101, 105, 109):
        assert s.active(step) and not s.due(step)
    assert s.due(110) and s.due(125)
    s.refresh(110, z)
    assert not s.due(119) and s.due(120)
    # a set left stale past its refresh time stays due
    assert s.due(1000)


def test_schedule_mask_batch_mask_and_stats():
    s = sr.SupportSchedule(warmup=0, every=5, beta=0.3, k=2)
    z = _stats_data()
    with pytest.raises(RuntimeError, match="refresh"):
        s.stats({"x": np.zeros(10, bool)})
    assert s.indices().size == 0
    mask = s.refresh(0, z)
    expected = np.zeros(10, bool)
    expected[:3] = True
    np.testing.assert_array_equal(mask, expected)
    np.testing.assert_array_equal(s.mask, expected)
    np.testing.assert_array_equal(s.indices(), [0, 1, 2])
    assert s.distances.shape == (10,)
    np.testing.assert_array_equal(s.batch_mask(np.array([2, 3, 0, 0, 9])), np.array([1, 0, 1, 1, 0], np.float32))
    with pytest.raises(IndexError):
        s.batch_mask(np.array([10]))

    near = np.array([1, 1, 0, 0, 0, 0, 0, 0, 0, 1], bool)
    expert = np.ones(10, int)
    never = np.zeros(10, bool)
    st = s.stats({"near_obstacle": near, "expert": expert, "never": never})
    assert st["near_obstacle"]["in_set"] == pytest.approx(2 / 3)
    assert st["near_obstacle"]["base"] == pytest.approx(0.3)
    assert st["near_obstacle"]["lift"] == pytest.approx((2 / 3) / 0.3)
    assert st["expert"] == {"in_set": 1.0, "base": 1.0, "lift": 1.0}
    assert st["never"]["in_set"] == 0.0 and np.isnan(st["never"]["lift"])
    with pytest.raises(ValueError, match="shape"):
        s.stats({"short": np.ones(3, bool)})
    with pytest.raises(ValueError, match="boolean"):
        s.stats({"counts": np.arange(10)})
    with pytest.raises(ValueError, match="fixed training set"):
        s.refresh(5, z[:9])


def test_schedule_use_control():
    z, u = _z_vs_zu_data()
    s = sr.SupportSchedule(warmup=0, every=1, beta=0.5, k=5, use_control=True, u_scale=10.0)
    with pytest.raises(ValueError, match="u_all"):
        s.refresh(0, z)
    np.testing.assert_array_equal(s.refresh(0, z, u), np.arange(100) >= 50)
    # without use_control, u_all is ignored and the ranking is in z alone
    s_z = sr.SupportSchedule(warmup=0, every=1, beta=0.5, k=5)
    np.testing.assert_array_equal(s_z.refresh(0, z, u), np.arange(100) < 50)


def test_schedule_validates_settings():
    for kwargs in ({"warmup": -1, "every": 1}, {"warmup": 0, "every": 0}, {"warmup": 0, "every": 1, "beta": 0.0},
                   {"warmup": 0, "every": 1, "k": 0}, {"warmup": 0, "every": 1, "u_scale": 0.0}):
        with pytest.raises(ValueError):
            sr.SupportSchedule(**kwargs)
