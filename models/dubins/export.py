"""Export a trained Dubins model as an oodtool bundle and check it against JAX.

The bundle (models/oodtool_export.py, `export_markov_bundle`): encoder
image uint8 [B, 32, 32, 3] -> z (the posterior mean), dynamics (z, u) -> (z_pred,
z_std) with a Gaussian prior, and the JVP of the mean along u. The check runs
each graph in onnxruntime on test data and compares with the JAX functions.
"""

import logging
import os

import numpy as np

from oodtool_export import export_markov_bundle
from model import U_MAX

logging.getLogger("onnx_ir").setLevel(logging.ERROR)


def export(out_dir, encode, dynamics, dz, name):
    return export_markov_bundle(
        out_dir, encoder=lambda o: encode(o)[0], dynamics=lambda z, u: dynamics(z, u)[0],
        prior_std=lambda z, u: dynamics(z, u)[1], obs_shape=(32, 32, 3), dz=dz, du=1,
        u_low=[-U_MAX], u_high=[U_MAX], name=name, obs_name="image", obs_dtype="uint8")


def check(out_dir, encode, dynamics, images, u, seed=0):
    """Max abs difference between onnxruntime and JAX for every graph output."""
    import jax
    import onnxruntime as ort

    def sess(f):
        return ort.InferenceSession(os.path.join(out_dir, f), providers=["CPUExecutionProvider"])

    z = np.asarray(sess("encoder.onnx").run(["z"], {"image": images})[0])
    z_jax = np.asarray(jax.jit(lambda o: encode(o)[0])(images))
    zp, zs = sess("dynamics.onnx").run(["z_pred", "z_std"], {"z": z_jax, "u": u})
    mean_jax, std_jax = (np.asarray(a) for a in jax.jit(dynamics)(z_jax, u))
    v = np.random.default_rng(seed).normal(size=u.shape).astype(np.float32)
    zp2, t = sess("jvp.onnx").run(["z_pred", "jvp"], {"z": z_jax, "u": u, "v": v})
    _, t_jax = jax.jvp(lambda uu: dynamics(z_jax, uu)[0], (u,), (v,))
    diff = {"encoder_z": float(np.abs(z - z_jax).max()), "dynamics_z_pred": float(np.abs(zp - mean_jax).max()),
            "dynamics_z_std": float(np.abs(zs - std_jax).max()), "jvp_z_pred": float(np.abs(zp2 - mean_jax).max()),
            "jvp_tangent": float(np.abs(t - np.asarray(t_jax)).max())}
    scale = {"z": float(np.abs(z_jax).max()), "jvp": float(np.abs(np.asarray(t_jax)).max())}
    return {"max_abs_diff": diff, "max_abs_value": scale, "n": int(len(images))}
