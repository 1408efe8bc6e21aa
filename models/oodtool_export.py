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


def _obs_spec(obs_shape, obs_dtype):
    """The encoder's input spec: a shape tuple for float32 (as before), a
    ShapeDtypeStruct with a symbolic batch dimension for uint8."""
    if obs_dtype == "float32":
        return ("B",) + tuple(obs_shape)
    if obs_dtype == "uint8":
        (b,) = jax.export.symbolic_shape("B")
        return jax.ShapeDtypeStruct((b,) + tuple(obs_shape), jnp.uint8)
    raise ValueError(f"obs_dtype must be 'float32' or 'uint8', not {obs_dtype!r}")


def export_markov_bundle(out_dir, *, encoder, dynamics, obs_shape, dz, du, u_low, u_high, name=None, obs_name="obs",
                         prior_std=None, obs_dtype="float32"):
    """`prior_std(z, u) -> std[B, dz]`, if given, makes the dynamics a Gaussian
    prior with mean `dynamics(z, u)`; `oodtool encode --samples K` samples it.
    `obs_dtype="uint8"` makes the encoder take uint8 observations (an image
    encoder that scales to [0, 1] inside the graph)."""
    os.makedirs(out_dir, exist_ok=True)
    obs_spec = _obs_spec(obs_shape, obs_dtype)
    _save(encoder, [obs_spec], [obs_name], ["z"], os.path.join(out_dir, "encoder.onnx"))
    if prior_std is None:
        _save(dynamics, [("B", dz), ("B", du)], ["z", "u"], ["z_pred"], os.path.join(out_dir, "dynamics.onnx"))
    else:
        _save(lambda z, u: (dynamics(z, u), prior_std(z, u)), [("B", dz), ("B", du)], ["z", "u"], ["z_pred", "z_std"],
              os.path.join(out_dir, "dynamics.onnx"))
    _save(jvp_of(dynamics), [("B", dz), ("B", du), ("B", du)], ["z", "u", "v"], ["z_pred", "jvp"],
          os.path.join(out_dir, "jvp.onnx"))
    manifest = {
        "format": "oodtool-world-model",
        "schema_version": SCHEMA_VERSION,
        "name": name or os.path.basename(os.path.normpath(out_dir)),
        "observations": [{"name": obs_name, "shape": list(obs_shape), "dtype": obs_dtype}],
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
            **({"prior": {"z": {"kind": "gaussian", "mean": "z_pred", "std": "z_std"}}} if prior_std else {}),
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


def export_recurrent_bundle(out_dir, *, observe, imagine, imagine_diff, obs_shape, deter, stoch, du, u_low, u_high,
                            name=None, obs_name="obs"):
    """Export a DreamerV3-style recurrent model (deter first, then stoch).

    - observe(deter_prev, stoch_prev, u_prev, obs) -> (deter, stoch_mode, stoch_probs): the posterior step;
    - imagine(deter, stoch, u) -> (deter_next, stoch_mode_next, stoch_probs_next): the prior step;
    - imagine_diff(deter, stoch, u) -> (deter_next, stoch_probs_next): the differentiable outputs the JVP is taken on
      (the one-hot mode has zero derivative).

    `stoch` is (groups, classes). The latent used for scoring is (deter, one-hot mode); the JVP graph returns the
    tangents of deter and of the class probabilities.
    """
    os.makedirs(out_dir, exist_ok=True)
    g, c = stoch
    obs_spec = ("B",) + tuple(obs_shape)
    _save(observe, [("B", deter), ("B", g, c), ("B", du), obs_spec], ["deter_prev", "stoch_prev", "u_prev", obs_name],
          ["deter", "stoch_mode", "stoch_probs"], os.path.join(out_dir, "observe.onnx"))
    _save(imagine, [("B", deter), ("B", g, c), ("B", du)], ["deter", "stoch", "u"],
          ["deter_next", "stoch_mode_next", "stoch_probs_next"], os.path.join(out_dir, "imagine.onnx"))

    def jvp(d, s, u, v):
        (dn, pn), (td, tp) = jax.jvp(lambda uu: imagine_diff(d, s, uu), (u,), (v,))
        return dn, pn, td, tp

    _save(jvp, [("B", deter), ("B", g, c), ("B", du), ("B", du)], ["deter", "stoch", "u", "v"],
          ["deter_next", "stoch_probs_next", "jvp_deter", "jvp_stoch_probs"], os.path.join(out_dir, "jvp.onnx"))
    manifest = {
        "format": "oodtool-world-model",
        "schema_version": SCHEMA_VERSION,
        "name": name or os.path.basename(os.path.normpath(out_dir)),
        "observations": [{"name": obs_name, "shape": list(obs_shape), "dtype": "float32"}],
        "latent": [{"name": "deter", "shape": [deter]}, {"name": "stoch", "shape": [g, c], "kind": "categorical"}],
        "control": {"dim": du, "low": [float(x) for x in u_low], "high": [float(x) for x in u_high]},
        "encoder": {
            "kind": "recurrent",
            "file": "observe.onnx",
            "observation_inputs": {obs_name: obs_name},
            "state_inputs": {"deter": "deter_prev", "stoch": "stoch_prev"},
            "control_input": "u_prev",
            "latent_outputs": {"deter": "deter", "stoch": "stoch_mode"},
        },
        "dynamics": {
            "file": "imagine.onnx",
            "latent_inputs": {"deter": "deter", "stoch": "stoch"},
            "control_input": "u",
            "latent_outputs": {"deter": "deter_next", "stoch": "stoch_mode_next"},
            "prior": {"stoch": {"kind": "categorical", "probs": "stoch_probs_next"}},
        },
        "jvp": {
            "file": "jvp.onnx",
            "latent_inputs": {"deter": "deter", "stoch": "stoch"},
            "control_input": "u",
            "tangent_input": "v",
            "latent_outputs": {"deter": "deter_next", "stoch": "stoch_probs_next"},
            "tangent_outputs": {"deter": "jvp_deter", "stoch": "jvp_stoch_probs"},
        },
    }
    with open(os.path.join(out_dir, "bundle.json"), "w") as f:
        json.dump(manifest, f, indent=2)
        f.write("\n")
    return manifest
