"""The recurrent Dubins model (models/dubins/rssm.py): episodes as padded
sequences, the filter against the exported step, the regularizer's mask, and
the Gaussian recurrent bundle in ONNX Runtime."""

import json
import os
import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest

sys.path.insert(0, os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "dubins"))

import rssm  # noqa: E402
from data import Split  # noqa: E402
from model import LossConfig  # noqa: E402

CFG = rssm.RssmConfig(deter=6, stoch=3, embed=8, depth=2, hidden=8, keypoints=2, dec_width=4)


def fake_split(tmp_path, lengths, seed=0):
    rng = np.random.default_rng(seed)
    n = sum(lengths)
    arrays = {"image": rng.integers(0, 256, size=(n, 32, 32, 3), dtype=np.uint8),
              "u": rng.uniform(-1.25, 1.25, size=(n, 1)).astype(np.float32),
              "episode": np.repeat(np.arange(len(lengths)), lengths),
              "near": rng.integers(0, 2, size=n), "expert": rng.integers(0, 2, size=n)}
    path = tmp_path / "split.npz"
    np.savez(path, **arrays)
    return Split(str(path))


@pytest.fixture(scope="module")
def model_and_params():
    rng = np.random.default_rng(1)
    return rssm.init_params(CFG, jax.random.PRNGKey(0), rng.integers(0, 256, size=(16, 32, 32, 3), dtype=np.uint8))


def test_episodes_pad_and_index_the_transitions(tmp_path):
    split = fake_split(tmp_path, [3, 1, 4])
    eps = rssm.Episodes(split, 5)
    assert eps.frame.tolist() == [[0, 1, 2, -1, -1], [3, -1, -1, -1, -1], [4, 5, 6, 7, -1]]
    # Transitions are data.Split's rows (every step with a successor), in order.
    assert split.rows.tolist() == [0, 1, 4, 5, 6]
    assert eps.trans.tolist() == [[0, 1, -1, -1, -1], [-1] * 5, [2, 3, 4, -1, -1]]
    b = eps.batch(np.array([1, 0]))
    assert b["valid"].tolist() == [[1, 0, 0, 0, 0], [1, 1, 1, 0, 0]]
    assert np.all(b["u"][0, 1:] == 0) and np.array_equal(b["obs"][1, 2], split.image[2])
    with pytest.raises(ValueError, match="more than the sequence length 3"):
        rssm.Episodes(split, 3)


def test_the_filter_is_the_step_carried_through_the_episode(tmp_path, model_and_params):
    model, params = model_and_params
    eps = rssm.Episodes(fake_split(tmp_path, [4, 2]), 4)
    b = eps.batch(np.arange(2))
    h_all, s_all = jax.jit(rssm.filter_fn(model, CFG))(params, b["obs"], b["u"])
    h, s, u_prev = jnp.zeros((2, CFG.deter)), jnp.zeros((2, CFG.stoch)), jnp.zeros((2, 1))
    for t in range(4):
        h, s, _ = model.apply({"params": params}, h, s, u_prev, b["obs"][:, t], method=rssm.Rssm.observe)
        np.testing.assert_allclose(h_all[:, t], h, atol=1e-5)
        np.testing.assert_allclose(s_all[:, t], s, atol=1e-5)
        u_prev = b["u"][:, t]


def test_the_hinge_acts_only_on_masked_steps(tmp_path, model_and_params):
    model, params = model_and_params
    eps = rssm.Episodes(fake_split(tmp_path, [4, 3]), 4)
    b = eps.batch(np.arange(2))
    b.pop("trans")
    lcfg = LossConfig(g=10.0)  # far above the untrained model's sensitivity: the hinge is active
    key = jax.random.PRNGKey(3)

    def grads(mask, lam):
        return jax.grad(lambda p: rssm.seq_losses(model, p, b, mask, lam, key, lcfg, True)[0])(params)

    none, some = np.zeros((2, 4), np.float32), np.zeros((2, 4), np.float32)
    some[0, 1] = 1.0
    flat = lambda t: np.concatenate([np.ravel(x) for x in jax.tree_util.tree_leaves(t)])  # noqa: E731
    base = flat(grads(none, 0.0))
    assert np.allclose(flat(grads(none, 5.0)), base)
    assert not np.allclose(flat(grads(some, 5.0)), base)
    _, metrics = rssm.seq_losses(model, params, b, some, 5.0, key, lcfg, True)
    assert 0 < float(metrics["reg"]) <= 10.0


def test_the_bundle_encodes_as_the_filter_does(tmp_path, model_and_params):
    import onnxruntime as ort
    from oodtool_export import export_recurrent_gaussian_bundle

    model, params = model_and_params
    p = {"params": params}
    out = tmp_path / "bundle"
    manifest = export_recurrent_gaussian_bundle(
        str(out), observe=lambda h, s, u, o: model.apply(p, h, s, u, o, method=rssm.Rssm.observe)[:2],
        imagine=lambda h, s, u: model.apply(p, h, s, u, method=rssm.Rssm.imagine)[:2], obs_shape=(32, 32, 3),
        deter=CFG.deter, stoch=CFG.stoch, du=1, u_low=[-1.25], u_high=[1.25], obs_name="image", obs_dtype="uint8")
    assert json.loads((out / "bundle.json").read_text()) == manifest
    assert [part["shape"] for part in manifest["latent"]] == [[CFG.deter], [CFG.stoch]]
    eps = rssm.Episodes(fake_split(tmp_path, [3, 3]), 3)
    b = eps.batch(np.arange(2))
    h_all, s_all = jax.jit(rssm.filter_fn(model, CFG))(params, b["obs"], b["u"])
    sess = ort.InferenceSession(str(out / "observe.onnx"), providers=["CPUExecutionProvider"])
    h, s, u_prev = np.zeros((2, CFG.deter), np.float32), np.zeros((2, CFG.stoch), np.float32), np.zeros((2, 1), np.float32)
    for t in range(3):
        h, s = sess.run(["deter", "stoch"], {"deter_prev": h, "stoch_prev": s, "u_prev": u_prev, "image": b["obs"][:, t]})
        np.testing.assert_allclose(h, h_all[:, t], atol=1e-5)
        np.testing.assert_allclose(s, s_all[:, t], atol=1e-5)
        u_prev = b["u"][:, t]
    jvp = ort.InferenceSession(str(out / "jvp.onnx"), providers=["CPUExecutionProvider"])
    u, v = np.full((2, 1), 0.3, np.float32), np.ones((2, 1), np.float32)
    _, _, td, ts = jvp.run(None, {"deter": h, "stoch": s, "u": u, "v": v})
    flat = rssm.flat_dynamics(model, params, CFG)
    _, tangent = jax.jvp(lambda x: flat(jnp.concatenate([h, s], -1), x), (u,), (v,))
    np.testing.assert_allclose(np.concatenate([td, ts], -1), tangent, atol=1e-5)


def test_the_learning_rate_decays_only_after_the_warm_up():
    import types

    from train_rssm import Trainer, parse_args

    args = parse_args(["--data", "d", "--steps", "6000", "--lr-decay", "cosine"])
    scale = lambda step: Trainer.lr_scale(types.SimpleNamespace(args=args), step, 2000)  # noqa: E731
    assert [scale(s) for s in (0, 1999, 2000)] == [1.0, 1.0, 1.0]
    assert scale(5999) == pytest.approx(0.1)
    assert scale(4000) == pytest.approx(0.55, abs=1e-3)  # the cosine's middle: (1 + 0.1) / 2
    steps = [scale(s) for s in range(2000, 6000)]
    assert all(a >= b for a, b in zip(steps, steps[1:]))
    args.lr_decay = "none"
    assert scale(5999) == 1.0
