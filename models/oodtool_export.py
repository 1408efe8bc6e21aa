"""Export a JAX world model as an oodtool bundle.

A bundle is a folder with `bundle.json` (the manifest, documented in the
README) and three ONNX graphs, all with a dynamic batch dimension first:

- encoder   obs -> z                         (Markov encoder)
- dynamics  (z, u) -> z_pred
- jvp       (z, u, v) -> (z_pred, J_u F(z, u) v), from jax.jvp

Use it for your own model:

    from oodtool_export import export_markov_bundle
    export_markov_bundle("my_bundle", encoder=enc_fn, dynamics=dyn_fn,
                         obs_shape=(64,), dz=32, du=2, u_low=[-1, -1], u_high=[1, 1])

where `enc_fn(obs[B, ...]) -> z[B, dz]` and `dyn_fn(z[B, dz], u[B, du]) -> z_pred[B, dz]`
are pure JAX functions with their parameters closed over.
"""

import json
import os

import jax
import jax.numpy as jnp
from jax2onnx import to_onnx

SCHEMA_VERSION = 1


def _save(fn, inputs, input_names, output_names, path):
    model = to_onnx(fn, inputs, input_names=input_names, output_names=output_names, model_name=os.path.basename(path))
    with open(path, "wb") as f:
        f.write(model.SerializeToString())


def jvp_of(dynamics):
    """(z, u, v) -> (F(z, u), J_u F(z, u) v): a forward-mode derivative along v."""

    def jvp(z, u, v):
        return jax.jvp(lambda uu: dynamics(z, uu), (u,), (v,))

    return jvp


def export_markov_bundle(out_dir, *, encoder, dynamics, obs_shape, dz, du, u_low, u_high, name=None, obs_name="obs"):
    os.makedirs(out_dir, exist_ok=True)
    obs_spec = ("B",) + tuple(obs_shape)
    _save(encoder, [obs_spec], [obs_name], ["z"], os.path.join(out_dir, "encoder.onnx"))
    _save(dynamics, [("B", dz), ("B", du)], ["z", "u"], ["z_pred"], os.path.join(out_dir, "dynamics.onnx"))
    _save(jvp_of(dynamics), [("B", dz), ("B", du), ("B", du)], ["z", "u", "v"], ["z_pred", "jvp"],
          os.path.join(out_dir, "jvp.onnx"))
    manifest = {
        "format": "oodtool-world-model",
        "schema_version": SCHEMA_VERSION,
        "name": name or os.path.basename(os.path.normpath(out_dir)),
        "observations": [{"name": obs_name, "shape": list(obs_shape), "dtype": "float32"}],
        "latent": [{"name": "z", "shape": [dz]}],
        "control": {"dim": du, "low": [float(x) for x in u_low], "high": [float(x) for x in u_high]},
        "encoder": {
            "kind": "markov",
            "file": "encoder.onnx",
            "observation_inputs": {obs_name: obs_name},
            "latent_outputs": {"z": "z"},
        },
        "dynamics": {
            "file": "dynamics.onnx",
            "latent_inputs": {"z": "z"},
            "control_input": "u",
            "latent_outputs": {"z": "z_pred"},
        },
        "jvp": {
            "file": "jvp.onnx",
            "latent_inputs": {"z": "z"},
            "control_input": "u",
            "tangent_input": "v",
            "latent_outputs": {"z": "z_pred"},
            "tangent_outputs": {"z": "jvp"},
        },
    }
    with open(os.path.join(out_dir, "bundle.json"), "w") as f:
        json.dump(manifest, f, indent=2)
        f.write("\n")
    return manifest
